// Sweeps: one analysis per peak demand or constraint value; the delay-bar chart of the API and the
// sensitivity curves (controllable congestion and delay against the swept value).

import { h, clear, fmtDate, badge, announce } from '../dom.js';
import { get, post, figure, TERMINAL } from '../api.js';
import { conv, unconv, unit, fmt } from '../units.js';
import { loadFigure, drawFigure } from '../components/plots.js';
import { sortableTable } from '../components/table.js';
import { items as errItems, markFields, errorBox } from '../components/errors.js';
import { field, optionsFieldset, readOptions } from '../components/options-form.js';
import { loadMeta } from '../meta.js';
import { screenBadge } from '../components/screen.js';

const PARAMS = {
  peak_demand_veh_h: { label: 'Peak demand', kind: null, unitText: 'veh/h', example: [4500, 5000, 5500, 6000] },
  hold_steps: { label: 'Hold length H', kind: null, unitText: 'steps', example: [5, 10, 20] },
  min_speed_limit_kmh: { label: 'Lowest speed limit', kind: 'speed', example: [20, 40, 60] },
  max_spatial_step_kmh: { label: 'Largest change between adjacent segments', kind: 'speed', example: [10, 20, 40] },
  max_temporal_step_kmh: { label: 'Largest change per step', kind: 'speed', example: [5, 10, 20] },
  // issue 29: one analysis per kept member of a calibration ensemble (submitted with scenario_ids, not from the form)
  ensemble_member: { label: 'Ensemble member', kind: null, unitText: 'member', example: null, api: true },
};
const paramUnit = (p) => (PARAMS[p]?.kind ? unit(PARAMS[p].kind) : PARAMS[p]?.unitText || '');
const paramValue = (p, v) => (PARAMS[p]?.kind ? conv(PARAMS[p].kind, v) : v);
const paramLabel = (p) => `${PARAMS[p]?.label || p} (${paramUnit(p)})`;

export async function list(root, ctx) {
  ctx.setTitle('Sweeps');
  root.append(h('h1', 'Sweeps and sensitivity'));
  const grid = h('div.grid.wide-left');
  const listPanel = h('section.panel', { 'aria-labelledby': 'sw-h' }, h('h2#sw-h', 'Sweeps'));
  const formPanel = h('section.panel', { 'aria-labelledby': 'swn-h' }, h('h2#swn-h', 'New sweep'));
  grid.append(listPanel, formPanel);
  root.append(grid);

  const { items } = await get('sweeps', { signal: ctx.signal, query: { limit: 1000 } });
  listPanel.append(sortableTable({
    rows: items,
    sort: { key: 'created_at', dir: 'descending' },
    empty: 'No sweeps yet.',
    columns: [
      { key: 'parameter', label: 'swept', header: true, render: (r) => h('a', { href: `#/sweeps/${r.id}` }, PARAMS[r.parameter]?.label || r.parameter) },
      { key: 'values', label: 'values', render: (r) => `${r.values.map((v) => fmt(paramValue(r.parameter, v), 0)).join(', ')} ${paramUnit(r.parameter)}` },
      { key: 'source', label: 'scenario', value: (r) => r.builtin || r.scenario_id, render: (r) => r.builtin || h('code', r.scenario_id.slice(0, 8)) },
      { key: 'status', label: 'status', render: (r) => badge(r.status) },
      { key: 'done', label: 'done', num: true, value: (r) => r.counts.succeeded || 0, render: (r) => `${r.counts.succeeded || 0} / ${r.analyses.length}` },
      { key: 'created_at', label: 'submitted', render: (r) => fmtDate(r.created_at) },
    ],
  }));

  // the form
  const [{ items: corridors }] = await Promise.all([get('corridors', { signal: ctx.signal, query: { limit: 1000 } }), loadMeta()]);
  const scenarioOptions = [['builtin', 'Built-in synthetic bottleneck']];
  for (const c of corridors) {
    const { items: sc } = await get(`corridors/${c.id}/scenarios`, { signal: ctx.signal, query: { limit: 1000 } });
    for (const s of sc) scenarioOptions.push([s.id, `${c.name}: ${s.name}`]);
  }
  const form = h('form', { novalidate: true });
  const paramSel = field({ name: 'parameter', label: 'Swept parameter', options: Object.entries(PARAMS).filter(([, v]) => !v.api).map(([k, v]) => [k, v.label]), value: 'peak_demand_veh_h' });
  const valuesId = 'sweep-values';
  const valuesInput = h('input', { type: 'text', id: valuesId, name: 'values', 'aria-describedby': `${valuesId}-hint` });
  const valuesUnit = h('span.unit');
  const valuesHint = h('div.hint', { id: `${valuesId}-hint` });
  const src = field({ name: 'source', label: 'Scenario', options: scenarioOptions, value: 'builtin' });
  const builtinFields = h('div.fields',
    field({ name: 'steps', label: 'Period', unitText: 'steps of 10 s', placeholder: '720', min: 1, max: 720, step: 1, hint: 'default 720 (2 h)' }),
    field({ name: 'peak_demand_veh_h', label: 'Peak demand of a constraint sweep', unitText: 'veh/h', placeholder: '5500', min: 0, step: 50, hint: 'default 5500' }));
  const paramEl = paramSel.querySelector('select');
  const srcEl = src.querySelector('select');
  function sync() {
    const p = paramEl.value;
    valuesUnit.textContent = ` (${paramUnit(p)})`;
    const ex = PARAMS[p].example.map((v) => String(Math.round(paramValue(p, v)))).join(', ');
    valuesHint.textContent = `comma-separated, e.g. ${ex}`;
    if (!valuesInput.value || valuesInput.dataset.auto === '1') { valuesInput.value = ex; valuesInput.dataset.auto = '1'; }
    const builtin = srcEl.value === 'builtin';
    builtinFields.hidden = !builtin;
    builtinFields.querySelector('[name="steps"]').disabled = !builtin;
    builtinFields.querySelector('[name="peak_demand_veh_h"]').disabled = !builtin || p === 'peak_demand_veh_h';
  }
  valuesInput.addEventListener('input', () => { valuesInput.dataset.auto = '0'; });
  paramEl.addEventListener('change', () => { valuesInput.dataset.auto = '1'; sync(); });
  srcEl.addEventListener('change', sync);
  const status = h('div', { 'aria-live': 'polite' });
  const submit = h('button', { type: 'submit' }, 'Start sweep');
  form.append(h('div.fields', src, paramSel),
    h('div.field', h('label', { for: valuesId }, 'Values', valuesUnit), valuesInput, valuesHint),
    builtinFields, h('details', h('summary', 'Options of every analysis (defaults apply when blank)'), ...optionsFieldset()),
    h('div.row', submit), status);
  formPanel.append(form);
  sync();

  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clear(status);
    markFields(form, []);
    const p = paramEl.value;
    const raw = valuesInput.value.split(/[,;\s]+/).filter(Boolean).map(Number);
    const values = raw.map((v) => (PARAMS[p].kind ? Math.round(unconv(PARAMS[p].kind, v) * 1000) / 1000 : v));
    const body = { parameter: p, values, options: readOptions(form) };
    if (srcEl.value === 'builtin') {
      body.builtin = 'synthetic-bottleneck';
      const steps = form.elements.namedItem('steps').value;
      const peak = form.elements.namedItem('peak_demand_veh_h');
      if (steps) body.steps = Number(steps);
      if (peak && !peak.disabled && peak.value) body.peak_demand_veh_h = Number(peak.value);
    } else body.scenario_id = srcEl.value;
    submit.disabled = true;
    try {
      const sw = await post('sweeps', body, { signal: ctx.signal });
      announce(`Sweep of ${sw.analyses.length} analyses queued`);
      ctx.go(`#/sweeps/${sw.id}`);
    } catch (e) {
      if (e.name === 'AbortError') return;
      const list0 = errItems(e).map((it) => ({ ...it, field: /^values\[/.test(it.field) ? 'values' : it.field }));
      const rest = markFields(form, list0);
      status.append(errorBox('The service refused the sweep:', rest.length ? rest : list0));
    } finally {
      submit.disabled = false;
    }
  });
  return { onUnits: () => ctx.rerender() };
}

function sensitivityFigure(sw) {
  const rows = sw.table.filter((r) => r.status === 'succeeded').sort((a, b) => a.value - b.value);
  const x = rows.map((r) => paramValue(sw.parameter, r.value));
  return {
    data: [
      { type: 'scatter', mode: 'lines+markers', name: 'controllable congestion (%)', x, y: rows.map((r) => (r.controllable_congestion ?? NaN) * 100),
        line: { color: '#1b6b33', width: 3 }, marker: { size: 9 }, hovertemplate: '%{x}: %{y:.1f} %<extra>controllable congestion</extra>' },
      { type: 'scatter', mode: 'lines+markers', name: 'delay per vehicle (min)', x, y: rows.map((r) => r.delay_per_vehicle_min), yaxis: 'y2',
        line: { color: '#a4161a', width: 3, dash: 'dot' }, marker: { size: 9, symbol: 'square' }, hovertemplate: '%{x}: %{y:.2f} min<extra>delay per vehicle</extra>' },
      { type: 'scatter', mode: 'lines+markers', name: 'minutes saved per vehicle', x, y: rows.map((r) => r.tt_reduced_per_vehicle_min), yaxis: 'y2',
        line: { color: '#0b5cad', width: 3 }, marker: { size: 9, symbol: 'diamond' }, hovertemplate: '%{x}: %{y:.2f} min<extra>minutes saved</extra>' },
    ],
    layout: {
      title: { text: `Sensitivity to ${PARAMS[sw.parameter]?.label.toLowerCase() || sw.parameter}` },
      xaxis: { title: { text: paramLabel(sw.parameter) }, zeroline: false, anchor: 'y2' },
      yaxis: { title: { text: 'controllable<br>congestion (%)' }, domain: [0.56, 1], zeroline: true, zerolinecolor: '#888' },
      yaxis2: { title: { text: 'minutes per<br>vehicle' }, domain: [0, 0.44], zeroline: true, zerolinecolor: '#888' },
      legend: { orientation: 'h', y: -0.3 },
      margin: { t: 50, r: 20, l: 80, b: 110 },
      height: 420,
    },
  };
}

export async function detail(root, ctx) {
  const [id] = ctx.params;
  let sw = await get(`sweeps/${id}`, { signal: ctx.signal });
  ctx.setTitle('Sweep');
  const head = h('div');
  const prog = h('div', { 'aria-live': 'polite' });
  const bars = h('div.figure.tall', { dataset: { figure: 'delay-bars' } });
  const sens = h('div.figure', { dataset: { figure: 'sensitivity' } });
  const tableBox = h('div');
  root.append(h('p.crumbs', h('a', { href: '#/sweeps' }, 'Sweeps'), ' / '), head, prog,
    h('div.grid',
      h('section.panel', { 'aria-labelledby': 'db-h' }, h('h2#db-h', 'Delay with and without control'), bars),
      h('section.panel', { 'aria-labelledby': 'se-h' }, h('h2#se-h', 'Sensitivity curves'), sens)),
    h('section.panel', { 'aria-labelledby': 'st-h' }, h('h2#st-h', 'Table'), tableBox));
  let drawnDone = -1;

  async function draw(force = false) {
    clear(head);
    const done = sw.counts.succeeded || 0;
    const ended = Object.entries(sw.counts).filter(([k]) => TERMINAL.has(k)).reduce((a, [, v]) => a + v, 0);
    head.append(h('div.row', h('h1', `Sweep of ${PARAMS[sw.parameter]?.label.toLowerCase() || sw.parameter}`), badge(sw.status)),
      h('p.muted', `${sw.builtin || `scenario ${sw.scenario_id}`} · values ${sw.values.map((v) => fmt(paramValue(sw.parameter, v), 0)).join(', ')} ${paramUnit(sw.parameter)} · submitted ${fmtDate(sw.created_at)}`));
    const band = sw.controllable_congestion_range;
    if (band) {  // an ensemble: CC as a range over the members, beside the members' table below
      head.append(h('div.msg', { role: 'note', dataset: { testid: 'cc-range' } },
        h('strong', `Controllable congestion ${fmt(100 * band.min, 1)}–${fmt(100 * band.max, 1)} %`),
        ` (median ${fmt(100 * band.median, 1)} %, width ${fmt(100 * band.width, 1)} points) over ${band.members.length} `
        + `member${band.members.length === 1 ? '' : 's'} of the calibration ensemble`
        + (band.complete ? '' : ' so far (not every member has finished)')
        + '. Each member is a calibration of the same day that meets the error goals and is stable: the spread is how '
        + 'much the answer depends on the fit.'));
    }
    clear(prog);
    if (ended < sw.analyses.length) {
      prog.append(h('section.panel', h('div.progress', h('strong', `${ended} of ${sw.analyses.length} analyses ended`),
        h('progress', { max: sw.analyses.length, value: ended, 'aria-label': 'analyses of the sweep ended' }))));
    }
    clear(tableBox);
    tableBox.append(sortableTable({
      rows: sw.table,
      sort: { key: 'value', dir: 'ascending' },
      columns: [
        { key: 'value', label: paramLabel(sw.parameter), num: true, header: true, render: (r) => h('a', { href: `#/analyses/${r.analysis_id}` }, fmt(paramValue(sw.parameter, r.value), sw.parameter === 'peak_demand_veh_h' ? 0 : 1)) },
        { key: 'status', label: 'status', render: (r) => badge(r.status) },
        { key: 'delay_per_vehicle_min', label: 'delay per vehicle (min)', num: true, render: (r) => fmt(r.delay_per_vehicle_min, 2) },
        { key: 'controllable_congestion', label: 'controllable congestion (%)', num: true, render: (r) => (r.controllable_congestion === null || r.controllable_congestion === undefined ? '–' : h('span', fmt(r.controllable_congestion * 100, 1), screenBadge(r))) },
        { key: 'tt_reduced_per_vehicle_min', label: 'minutes saved per vehicle', num: true, render: (r) => fmt(r.tt_reduced_per_vehicle_min, 2) },
        { key: 'uncontrolled_delay_veh_h', label: 'delay, no control (veh·h)', num: true, render: (r) => fmt(r.uncontrolled_delay_veh_h, 1) },
        { key: 'controlled_delay_veh_h', label: 'delay, with control (veh·h)', num: true, render: (r) => fmt(r.controlled_delay_veh_h, 1) },
        { key: 'error', label: 'error', render: (r) => r.error || '' },
      ],
    }));
    if (force || done !== drawnDone) {
      drawnDone = done;
      if (done > 0) {
        await Promise.all([
          loadFigure(bars, () => figure(`sweeps/${id}/figures/delay-bars`, { signal: ctx.signal }), { label: 'Delay per vehicle with and without control for each value of the sweep' }),
          drawFigure(sens, sensitivityFigure(sw), { label: 'Sensitivity curves: controllable congestion and delay against the swept value' }),
        ]);
      } else {
        for (const el of [bars, sens]) { clear(el); el.append(h('div.placeholder', 'The charts appear when the first analysis of the sweep has finished.')); }
      }
    }
    return ended < sw.analyses.length;
  }
  if (await draw(true)) {
    ctx.every(1500, async () => {
      sw = await get(`sweeps/${id}`, { signal: ctx.signal });
      return draw();
    });
  }
  return { onUnits: () => draw(true) };
}
