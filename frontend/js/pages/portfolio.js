// Portfolio: the congestion-vs-controllability decision chart over every finished analysis (each
// point opens its result) and a sortable table beside it.

import { h, clear } from '../dom.js';
import { get, figure } from '../api.js';
import { fmt } from '../units.js';
import { loadFigure } from '../components/plots.js';
import { sortableTable } from '../components/table.js';
import { HEADLINE, headlineValue } from '../components/headline.js';
import { screenBadge } from '../components/screen.js';

const ID_RE = /^[0-9a-f]{32}$|^[0-9a-f-]{36}$/i;

function idOfPoint(pt, items) {
  const cd = pt.customdata;
  const cands = Array.isArray(cd) ? cd : [cd];
  for (const c of cands) if (typeof c === 'string' && items.some((a) => a.id === c)) return c;
  for (const c of cands) if (typeof c === 'string' && ID_RE.test(c)) return c;
  if (pt.id && items.some((a) => a.id === pt.id)) return pt.id;
  // nearest finished analysis to the clicked point (x: delay per vehicle, y: controllable congestion)
  let best = null;
  let bestD = Infinity;
  for (const a of items) {
    const x = a.result?.delay_per_vehicle_min;
    const y = a.result?.controllable_congestion;
    if (typeof x !== 'number' || typeof y !== 'number') continue;
    for (const yy of [y, y * 100]) {
      const d = Math.hypot((x - pt.x) / (Math.abs(pt.x) + 1), (yy - pt.y) / (Math.abs(pt.y) + 1));
      if (d < bestD) { bestD = d; best = a.id; }
    }
  }
  return bestD < 0.05 ? best : null;
}

/** Quadrant names from the figure's threshold lines and quadrant annotations (best effort). */
function quadrantOf(fig) {
  const layout = fig.layout || {};
  const shapes = layout.shapes || [];
  const vx = shapes.find((s) => s.type === 'line' && s.x0 === s.x1 && s.xref !== 'paper');
  const hy = shapes.find((s) => s.type === 'line' && s.y0 === s.y1 && s.yref !== 'paper');
  const notes = (layout.annotations || []).filter((n) => typeof n.text === 'string' && /action|deploy|atm|capacity/i.test(n.text));
  if (!vx || !hy || notes.length < 3) return null;
  const xt = Number(vx.x0);
  const yt = Number(hy.y0);
  const named = notes.map((n) => ({ text: n.text.replace(/<[^>]+>/g, ' ').replace(/\s+/g, ' ').trim(), x: n.x, y: n.y, xref: n.xref, yref: n.yref }));
  const side = (n, axis) => {
    const v = Number(n[axis]);
    const ref = axis === 'x' ? n.xref : n.yref;
    if (ref && ref.includes('paper')) return v >= 0.5;
    return axis === 'x' ? v >= xt : v >= yt;
  };
  const percent = /%/.test(JSON.stringify((layout.yaxis || {}).title || ''));
  return (x, cc) => {
    if (typeof x !== 'number' || typeof cc !== 'number') return null;
    const y = percent ? cc * 100 : cc;
    const sameX = named.filter((n) => side(n, 'x') === (x >= xt));
    const q = sameX.length === 1 ? sameX[0] : sameX.find((n) => side(n, 'y') === (y >= yt));
    return q ? q.text : null;
  };
}

/** Widen a fixed axis range so that every point shows (e.g. a negative controllable congestion). */
export function fitRange(fig) {
  const layout = fig.layout || {};
  for (const axis of ['x', 'y']) {
    const ax = layout[`${axis}axis`];
    if (!ax || !Array.isArray(ax.range)) continue;
    const vals = (fig.data || []).filter((t) => !t.xaxis || t.xaxis === 'x')
      .flatMap((t) => (Array.isArray(t[axis]) ? t[axis] : [])).filter((v) => typeof v === 'number' && Number.isFinite(v));
    if (!vals.length) continue;
    const [lo, hi] = ax.range;
    const span = Math.abs(hi - lo) || 1;
    const min = Math.min(...vals);
    const max = Math.max(...vals);
    if (min < lo) ax.range = [min - 0.06 * span, ax.range[1]];
    if (max > ax.range[1]) ax.range = [ax.range[0], max + 0.06 * span];
  }
  return fig;
}

export async function render(root, ctx) {
  ctx.setTitle('Portfolio');
  root.append(h('h1', 'Portfolio: how congested, how controllable'));
  const grid = h('div.grid.stack');
  const chart = h('div.figure.tall', { dataset: { figure: 'decision-chart' } });
  const chartPanel = h('section.panel', { 'aria-labelledby': 'dc-h' }, h('h2#dc-h', 'Decision chart'),
    h('p.hint', 'x: delay per vehicle without control; y: controllable congestion (the share of that delay speed limits remove). Open markers (legend "screen") are screening estimates, their error bars ± the stated error. Click a point to open its result.'),
    chart);
  const tablePanel = h('section.panel', { 'aria-labelledby': 'pt-h' }, h('h2#pt-h', 'Finished analyses'));
  grid.append(chartPanel, tablePanel);
  root.append(grid);

  const { items } = await get('analyses', { signal: ctx.signal, query: { status: 'succeeded', limit: 1000 } });
  const div = await loadFigure(chart, async () => fitRange(await figure('decision-chart', { signal: ctx.signal })), { label: 'Decision chart: congestion versus controllability of every finished analysis' });
  let classify = null;
  if (div) {
    classify = quadrantOf({ layout: div.layout });
    div.on('plotly_click', (ev) => {
      const pt = ev && ev.points && ev.points[0];
      if (!pt) return;
      const id = idOfPoint(pt, items);
      if (id) ctx.go(`#/analyses/${id}`);
    });
  }
  const short = { delay_per_vehicle: 'delay per vehicle (min)', controllable_congestion: 'controllable congestion (%)', minutes_saved: 'minutes saved per vehicle' };
  const cols = [
    { key: 'label', label: 'analysis', header: true, render: (r) => h('a', { href: `#/analyses/${r.id}` }, r.label) },
    ...HEADLINE.filter((it) => short[it.key]).map((it) => ({
      key: it.key, label: short[it.key], num: true,
      value: (r) => headlineValue(r.result, it),
      render: (r) => (it.key === 'controllable_congestion' ? h('span', fmt(headlineValue(r.result, it), it.digits), screenBadge(r.result)) : fmt(headlineValue(r.result, it), it.digits)),
    })),
  ];
  if (classify) {
    cols.push({ key: 'quadrant', label: 'decision', value: (r) => classify(r.result?.delay_per_vehicle_min, r.result?.controllable_congestion) || '' });
  }
  clear(tablePanel);
  tablePanel.append(h('h2#pt-h', 'Finished analyses'), sortableTable({
    caption: `${items.length} finished analys${items.length === 1 ? 'is' : 'es'}`,
    rows: items,
    sort: { key: 'delay_per_vehicle', dir: 'descending' },
    empty: 'No finished analyses yet: start one from New analysis.',
    columns: cols,
  }));
}
