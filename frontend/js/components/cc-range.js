// Controllable congestion as a range over a calibration ensemble's kept fits (issue 29): the band beside
// the headline number and the members' table. The range comes from the analysis's own summary (a study day
// fitted K times) or from its ensemble sweep (one analysis per member).
import { h } from '../dom.js';
import { fmt } from '../units.js';
import { sortableTable } from './table.js';

const pct = (x, d = 1) => (x === null || x === undefined ? '–' : `${fmt(100 * x, d)} %`);

/** the band's one line, for the headline card */
export function bandText(band) {
  const n = band.members.length;
  return `range ${fmt(100 * band.min, 1)}–${fmt(100 * band.max, 1)} % over ${n} fit${n === 1 ? '' : 's'}`;
}

/** the panel: what the range is and every kept member's row */
export function rangePanel(band) {
  const rows = band.members.map((m) => ({ ...m, member: Number(m.member) }));
  return h('section.panel', { 'aria-labelledby': 'range-h', dataset: { testid: 'cc-range-members' } },
    h('h2#range-h', 'How sure is the number'),
    h('p', `Controllable congestion is ${pct(band.min)} to ${pct(band.max)} (median ${pct(band.median)}, width `
      + `${fmt(100 * band.width, 1)} points) over ${rows.length} calibrations of the same day that meet the error goals `
      + 'and pass the stability check. The spread is how much the answer depends on the fit.'),
    sortableTable({
      rows,
      sort: { key: 'member', dir: 'ascending' },
      columns: [
        { key: 'member', label: 'fit', num: true, header: true, render: (r) => (r.analysis_id ? h('a', { href: `#/analyses/${r.analysis_id}` }, String(r.member)) : String(r.member)) },
        { key: 'label', label: 'bounds and start', render: (r) => r.label || '' },
        { key: 'tts_error', label: 'TTS error', num: true, render: (r) => pct(r.tts_error) },
        { key: 'mape_speed', label: 'speed MAPE', num: true, render: (r) => pct(r.mape_speed) },
        { key: 'mape_density', label: 'density MAPE', num: true, render: (r) => pct(r.mape_density) },
        { key: 'stability_diverged', label: 'perturbations diverged', num: true, render: (r) => (r.stability_diverged ?? '–') },
        { key: 'controllable_congestion', label: 'controllable congestion', num: true, render: (r) => pct(r.controllable_congestion) },
      ],
    }));
}
