// The fit report of an observed scenario: the uncontrolled model against the observed day (the same
// figures as `ccong simulate --observed`), shown before its controllable congestion so a planner can
// judge the model first.

import { h } from '../dom.js';
import { fmt } from '../units.js';
import { kv } from './table.js';

const pct = (x) => (typeof x === 'number' ? `${fmt(100 * x, 1)} %` : '–');

/** One line of a fit's stability check (report.stability). */
function stabilityText(st) {
  const size = `±${fmt(100 * st.perturbation, 0)} %`;
  if (st.stable) return `stable: none of ${st.tried} changes of ${size} diverges`;
  const w = st.worst || {};
  return `UNSTABLE: ${st.diverged} of ${st.tried} changes of ${size} diverge (first: ${w.parameter} of segment ${w.segment} ${w.sign})`;
}

/** A panel for scenario.observed.fit_report, or null when the scenario has none. */
export function fitReportPanel(report) {
  if (!report || typeof report !== 'object') return null;
  const segs = Array.isArray(report.segment_mape_speed) ? report.segment_mape_speed : [];
  const worst = segs.length ? segs.indexOf(Math.max(...segs)) : -1;
  const st = report.stability && typeof report.stability === 'object' ? report.stability : null;
  return h('section.panel', { 'aria-labelledby': 'fit-h', dataset: { testid: 'fit-report' } },
    h('h2#fit-h', 'Model fit to the observed day'),
    h('p.hint', 'The calibrated model without control, re-simulated from the observed first row, against the observed fields.'),
    kv([
      ['TTS observed', `${fmt(report.tts_observed_veh_h, 1)} veh·h`],
      ['TTS model', `${fmt(report.tts_simulated_veh_h, 1)} veh·h`],
      ['TTS error', h('span', { dataset: { key: 'tts_error' } }, pct(report.tts_error))],
      ['MAPE speed', h('span', { dataset: { key: 'mape_speed' } }, pct(report.mape_speed))],
      ['MAPE density', h('span', { dataset: { key: 'mape_density' } }, pct(report.mape_density))],
      ['worst speed fit', worst >= 0 ? `segment ${worst} (${pct(segs[worst])})` : undefined],
      ['stability', st ? h('span', { dataset: { key: 'stability', stable: String(Boolean(st.stable)) } },
        stabilityText(st)) : undefined],
    ]),
    st && !st.stable ? h('div.msg.warn', { role: 'note', dataset: { testid: 'fit-unstable' } },
      h('strong', 'This fit sits on a stability edge. '),
      `${st.diverged} of ${st.tried} changes of ±${fmt(100 * st.perturbation, 0)} % to one fitted parameter make the model diverge; `
      + 'its controllable congestion may not hold for a model a little different. Re-calibrate (e.g. other bounds) '
      + 'or compare the members of a calibration ensemble.') : null,
    segs.length ? h('div.table-wrap', h('table.compact', h('caption', 'Speed error (MAPE) per segment'),
      h('thead', h('tr', h('th', { scope: 'col' }, 'segment'), h('th.num', { scope: 'col' }, 'MAPE speed'))),
      h('tbody', segs.map((e, i) => h('tr', h('th', { scope: 'row' }, String(i)), h('td.num', pct(e))))))) : null);
}
