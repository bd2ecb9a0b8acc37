// What the service offers (GET /api/v1/meta): the control kinds with their settings, the measures, the
// file formats, the figures, the constraints a sweep can vary and the fidelities of an analysis. Nothing of these lists is written in
// the dashboard: pages await loadMeta() once, then read them here.

import { get } from './api.js';

let current = null;
let pending = null;

/** the service's lists, fetched once per page load */
export async function loadMeta() {
  if (current) return current;
  if (!pending) pending = get('meta').then((m) => { current = m; return m; }).finally(() => { pending = null; });
  return pending;
}

/** the lists loaded so far (empty before loadMeta resolved) */
export function meta() {
  return current || { controls: [], measures: [], formats: { corridor: [], array: [], source: [] }, figures: [], constraints: [], fidelities: [] };
}

export const controlOf = (key) => meta().controls.find((c) => c.key === key);
export const measureOf = (key) => meta().measures.find((m) => m.key === key);
export const figureTitle = (name) => (meta().figures.find((f) => f.name === name) || { title: name }).title;
