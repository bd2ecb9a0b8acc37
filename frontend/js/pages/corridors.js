// Corridors: the list, uploads (JSON or CSV) with the service's errors next to the row or field
// they name, and a corridor's page (schematic, segments, scenarios).

import { h, clear, fmtDate, announce, newId } from '../dom.js';
import { get, upload, ApiError } from '../api.js';
import { conv, unit, fmt, show } from '../units.js';
import { sortableTable, kv } from '../components/table.js';
import { schematic, describe } from '../components/schematic.js';
import { items, locate, errorBox } from '../components/errors.js';
import { observedForm } from '../components/observed-form.js';
import { stationForm } from '../components/station-form.js';
import { loadMeta, meta } from '../meta.js';

// ---- segment table (preview and corridor page) ----

const SEG_COLUMNS = [
  { key: 'length_km', label: () => `length (${unit('length')})`, v: (s) => fmt(conv('length', s.length_km), 3) },
  { key: 'lanes', label: () => 'lanes', v: (s) => fmt(s.lanes, s.lanes % 1 ? 2 : 0) },
  { key: 'v_free_kmh', label: () => `free-flow speed (${unit('speed')})`, v: (s) => fmt(conv('speed', s.v_free_kmh), 1) },
  { key: 'rho_cr_veh_km_lane', label: () => `critical density (${unit('density')})`, v: (s) => fmt(conv('density', s.rho_cr_veh_km_lane), 1) },
  { key: 'alpha', label: () => 'α', v: (s) => fmt(s.alpha, 2) },
  { key: 'tau_s', label: () => 'τ (s)', v: (s) => fmt(s.tau_s, 1) },
  { key: 'nu_km2_h', label: () => `ν (${unit('area')})`, v: (s) => fmt(conv('area', s.nu_km2_h), 1) },
  { key: 'kappa_veh_km_lane', label: () => `κ (${unit('density')})`, v: (s) => fmt(conv('density', s.kappa_veh_km_lane), 1) },
];

/** errs: [{row, column, message}] */
export function segmentTable(def, errs = [], caption = 'Segments (upstream first)') {
  const cz = def.control_zone || {};
  const table = h('table', h('caption', caption));
  table.append(h('thead', h('tr', h('th', { scope: 'col' }, '#'), SEG_COLUMNS.map((c) => h('th.num', { scope: 'col' }, c.label())), h('th', { scope: 'col' }, 'control'))));
  const tbody = h('tbody');
  (def.segments || []).forEach((sg, i) => {
    const rowErrs = errs.filter((e) => e.row === i);
    const inZone = i >= cz.first_segment && i <= cz.last_segment;
    const tr = h('tr', { class: [rowErrs.length ? 'bad' : '', inZone ? 'zone' : ''].join(' ') },
      h('th', { scope: 'row' }, String(i)),
      SEG_COLUMNS.map((c) => {
        const bad = rowErrs.some((e) => e.column === c.key);
        const v = typeof sg[c.key] === 'number' ? c.v(sg) : String(sg[c.key] ?? '–');
        return h('td.num', { class: bad ? 'bad' : '' }, v);
      }),
      h('td', inZone ? 'speed limits' : ''));
    tbody.append(tr);
    if (rowErrs.length) {
      tbody.append(h('tr.bad', h('td', { colspan: SEG_COLUMNS.length + 2 },
        rowErrs.map((e) => h('div.row-error', { role: 'note' }, `segment ${i}${e.column ? `, ${e.column}` : ''}: ${e.message}`)))));
    }
  });
  table.append(tbody);
  return h('div.table-wrap', table);
}

function csvParse(text) {
  const lines = text.split(/\r?\n/).filter((l) => l.trim() && !l.trimStart().startsWith('#'));
  const rows = lines.map((l) => l.split(',').map((c) => c.trim()));
  return { header: rows[0] || [], rows: rows.slice(1) };
}

function csvTable(name, parsed, errs) {
  const table = h('table', h('caption', `${name} (${parsed.rows.length} rows)`));
  table.append(h('thead', h('tr', h('th', { scope: 'col' }, 'row'), parsed.header.map((c) => h('th', { scope: 'col' }, c)))));
  const tbody = h('tbody');
  const shown = new Set([...parsed.rows.keys()].filter((i) => i < 12));
  for (const e of errs) if (e.row >= 1) shown.add(e.row - 1);
  [...shown].sort((a, b) => a - b).forEach((i) => {
    const r = parsed.rows[i];
    if (!r) return;
    const rowErrs = errs.filter((e) => e.row === i + 1);
    tbody.append(h('tr', { class: rowErrs.length ? 'bad' : '' }, h('th', { scope: 'row' }, String(i + 1)),
      r.map((c, j) => h('td', { class: rowErrs.some((e) => e.column === parsed.header[j]) ? 'bad' : '' }, c))));
    if (rowErrs.length) {
      tbody.append(h('tr.bad', h('td', { colspan: parsed.header.length + 1 }, rowErrs.map((e) => h('div.row-error', { role: 'note' }, `row ${i + 1}: ${e.message}`)))));
    }
  });
  if (parsed.rows.length > shown.size) tbody.append(h('tr', h('td.muted', { colspan: parsed.header.length + 1 }, `… ${parsed.rows.length - shown.size} more rows`)));
  table.append(tbody);
  return h('div.table-wrap', table);
}

function schematicBlock(def, ramps) {
  return h('div.schematic', { dataset: { testid: 'schematic' } }, schematic(def, ramps),
    h('div.legend',
      h('span', h('span.sw', { style: { background: '#56626e' } }), 'road (width ∝ lanes)'),
      h('span', h('span.sw', { style: { background: '#fdf0c8' } }), 'control zone'),
      h('span', h('span.sw', { style: { background: '#1b6b33' } }), 'on-ramp'),
      h('span', h('span.sw', { style: { background: '#7a4b00' } }), 'off-ramp')),
    h('p.sr-only', describe(def, ramps)));
}

// ---- the list and upload ----

export async function list(root, ctx) {
  ctx.setTitle('Corridors');
  await loadMeta();  // the corridor formats the upload accepts
  root.append(h('h1', 'Corridors'));
  const grid = h('div.grid.wide-left');
  const listPanel = h('section.panel', { 'aria-labelledby': 'corr-list-h' }, h('h2#corr-list-h', 'Stored corridors'));
  const uploadPanel = h('section.panel', { 'aria-labelledby': 'corr-up-h' });
  const side = h('div', uploadPanel); // the two uploads, one above the other
  grid.append(listPanel, side);
  root.append(grid);
  const previewPanel = h('section.panel', { 'aria-labelledby': 'corr-prev-h', hidden: true });
  root.append(previewPanel);

  const listBody = h('div', h('p.muted', 'Loading…'));
  listPanel.append(listBody);
  async function refresh() {
    const { items: rows } = await get('corridors', { signal: ctx.signal, query: { limit: 1000 } });
    clear(listBody);
    listBody.append(sortableTable({
      caption: `${rows.length} corridor${rows.length === 1 ? '' : 's'}`,
      sort: { key: 'created_at', dir: 'descending' },
      empty: 'No corridors yet: upload one, or run the built-in synthetic bottleneck from New analysis.',
      rows,
      columns: [
        { key: 'name', label: 'name', header: true, render: (r) => h('a', { href: `#/corridors/${r.id}` }, r.name) },
        { key: 'n_segments', label: 'segments', num: true },
        { key: 'length_km', label: `length (${unit('length')})`, num: true, render: (r) => fmt(conv('length', r.length_km), 2) },
        { key: 'created_at', label: 'stored', render: (r) => fmtDate(r.created_at) },
        { key: 'go', label: '', sortable: false, render: (r) => h('a', { href: `#/new?corridor=${r.id}` }, 'analyse…') },
      ],
    }));
  }

  // upload form
  const fileId = newId('file');
  const fileInput = h('input', { type: 'file', id: fileId, name: 'file', accept: meta().formats.corridor.map((f) => f.extension).join(','), multiple: true, 'aria-describedby': `${fileId}-hint` });
  const status = h('div', { 'aria-live': 'polite' });
  const submit = h('button', { type: 'submit', disabled: true }, 'Upload corridor');
  const form = h('form', { novalidate: true },
    h('div.field', h('label', { for: fileId }, 'Corridor file(s)'), fileInput,
      h('div.hint', { id: `${fileId}-hint` },
        'A corridor or full scenario JSON (',
        h('a', { href: '/docs#/corridors' }, 'schema'),
        '), or the CSV pair: a segment table and a time series (units in the column names, e.g. length_m, v_free_mph). ',
        'Units inside are metric; CSV columns may be US.')),
    h('div.row', submit), status);
  uploadPanel.append(h('h2#corr-up-h', 'Upload a corridor'), form);

  // an observed day: the corridor is built from the fields and the calibrated parameters, with its scenario
  const obsPanel = h('section.panel', { 'aria-labelledby': 'corr-obs-h', dataset: { testid: 'observed-upload' } },
    h('h2#corr-obs-h', 'Upload an observed day'),
    h('p.hint', 'Observed speed, density and flow fields of one corridor and period (e.g. from ', h('code', 'ccong fields'),
      ') with their calibrated parameters: the corridor and its observed scenario are created together, and the result shows the observed time-space diagram beside the modelled ones.'),
    observedForm({
      path: 'corridors', button: 'Upload observed day', signal: ctx.signal,
      onStored: async (c, status) => {
        status.append(h('div.msg.ok', { role: 'status' }, 'Stored corridor ', h('a', { href: `#/corridors/${c.id}` }, c.name),
          ` (${c.n_segments} segments, ${show('length', c.length_km, 2)}) with its observed scenario: `,
          h('a', { href: `#/new?corridor=${c.id}&scenario=${c.scenario_id}` }, 'analyse it')));
        announce(`Corridor ${c.name} stored from the observed day`);
        await refresh();
      },
    }));
  side.append(obsPanel, stationForm({ signal: ctx.signal }));

  let picked = []; // [{file, text, kind: 'json'|'segments'|'series', parsed}]
  async function readFiles() {
    picked = [];
    for (const file of fileInput.files) {
      const text = await file.text();
      if (/\.json$/i.test(file.name) || file.type === 'application/json') {
        let parsed = null;
        try { parsed = JSON.parse(text); } catch (e) { parsed = { __error: e.message }; }
        picked.push({ file, text, kind: 'json', parsed });
      } else {
        const parsed = csvParse(text);
        const kind = parsed.header.some((c) => c.startsWith('demand')) ? 'series' : 'segments';
        picked.push({ file, text, kind, parsed });
      }
    }
    submit.disabled = picked.length === 0;
    drawPreview([]);
  }

  function drawPreview(errs) {
    clear(previewPanel);
    previewPanel.hidden = picked.length === 0;
    if (!picked.length) return;
    previewPanel.append(h('h2#corr-prev-h', 'Preview of the upload'));
    for (const p of picked) {
      if (p.kind === 'json') {
        if (p.parsed.__error) {
          previewPanel.append(h('div.msg.error', `${p.file.name} is not valid JSON: ${p.parsed.__error}`));
          continue;
        }
        const def = p.parsed;
        if (Array.isArray(def.segments) && def.segments.length) {
          const segErrs = errs.filter((e) => e.table === 'segments');
          const czErrs = errs.filter((e) => (e.path || '').startsWith('control_zone'));
          previewPanel.append(h('h3', def.name || p.file.name));
          if (def.control_zone && def.segments.every((sg) => typeof sg.length_km === 'number' && typeof sg.lanes === 'number')) {
            previewPanel.append(schematicBlock(def, { on_ramps: def.on_ramps || [], off_ramps: def.off_ramps || [], known: 'demand_veh_h' in def }));
          }
          previewPanel.append(h('p', { dataset: { field: 'control_zone' }, class: czErrs.length ? 'row-error' : '' },
            def.control_zone ? `Control zone: segments ${def.control_zone.first_segment}–${def.control_zone.last_segment}` : 'No control zone given',
            czErrs.map((e) => h('span.field-error', { style: { display: 'block' } }, `${e.path}: ${e.message}`))));
          previewPanel.append(segmentTable(def, segErrs));
        } else {
          previewPanel.append(h('p.muted', `${p.file.name}: no segments to preview.`));
        }
      } else {
        const fileErrs = errs.filter((e) => e.table === 'csv' && (!e.file || e.file === p.file.name ||
          (picked.filter((q) => q.kind !== 'json').length === 1)));
        previewPanel.append(h('h3', `${p.file.name}: ${p.kind === 'series' ? 'time series' : 'segment table'}`), csvTable(p.file.name, p.parsed, fileErrs));
      }
    }
  }

  fileInput.addEventListener('change', () => { clear(status); fileInput.removeAttribute('aria-invalid'); readFiles(); });
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    if (!picked.length) return;
    clear(status);
    const fd = new FormData();
    const json = picked.find((p) => p.kind === 'json');
    if (json) fd.append('file', json.file, json.file.name);
    else {
      const seg = picked.find((p) => p.kind === 'segments');
      const ser = picked.find((p) => p.kind === 'series');
      if (seg) fd.append('file', seg.file, seg.file.name);
      if (ser) fd.append(seg ? 'series' : 'file', ser.file, ser.file.name);
    }
    submit.disabled = true;
    status.append(h('p.muted', 'Uploading…'));
    try {
      const c = await upload('corridors', fd, { signal: ctx.signal });
      clear(status);
      status.append(h('div.msg.ok', { role: 'status' }, 'Stored corridor ', h('a', { href: `#/corridors/${c.id}` }, c.name),
        ` (${c.n_segments} segments, ${show('length', c.length_km, 2)})`,
        c.scenario_id ? ['; its series were stored as a scenario: ', h('a', { href: `#/new?corridor=${c.id}&scenario=${c.scenario_id}` }, 'analyse it')] : '.'));
      announce(`Corridor ${c.name} stored`);
      drawPreview([]);
      await refresh();
    } catch (e) {
      if (e.name === 'AbortError') return;
      const list0 = items(e);
      const located = list0.map((it) => ({ ...it, ...locate(it) }));
      clear(status);
      status.append(errorBox(`The service refused the upload${e instanceof ApiError && e.status ? ` (${e.status})` : ''}:`, list0));
      fileInput.setAttribute('aria-invalid', 'true');
      drawPreview(located);
      announce(`Upload refused: ${list0.length} problem${list0.length > 1 ? 's' : ''}`);
    } finally {
      submit.disabled = picked.length === 0;
    }
  });

  await refresh();
  return { onUnits: () => ctx.rerender() };
}

// ---- one corridor ----

export async function detail(root, ctx) {
  const [id] = ctx.params;
  const c = await get(`corridors/${id}`, { signal: ctx.signal });
  const { items: scenarios } = await get(`corridors/${id}/scenarios`, { signal: ctx.signal, query: { limit: 1000 } });
  let ramps = { on_ramps: [], off_ramps: [], known: false };
  if (scenarios.length) {
    const first = await get(`scenarios/${scenarios[0].id}`, { signal: ctx.signal });
    ramps = { on_ramps: first.scenario.on_ramps || [], off_ramps: first.scenario.off_ramps || [], known: true };
  }
  ctx.setTitle(c.name);
  const def = c.definition;
  root.append(h('p.crumbs', h('a', { href: '#/corridors' }, 'Corridors'), ' / '), h('h1', c.name));
  root.append(h('section.panel', { 'aria-labelledby': 'schem-h' }, h('h2#schem-h', 'Schematic'), schematicBlock(def, ramps)));
  const grid = h('div.grid');
  grid.append(h('section.panel', { 'aria-labelledby': 'params-h' }, h('h2#params-h', 'Corridor'),
    kv([
      ['segments', String(c.n_segments)],
      ['length', show('length', c.length_km, 2)],
      ['control zone', `segments ${def.control_zone.first_segment}–${def.control_zone.last_segment}`],
      ['capacity', `${fmt(def.capacity_veh_h_lane, 0)} veh/h/lane`],
      ['jam density', show('density', def.rho_max_veh_km_lane, 0)],
      ['time step', `${fmt(def.step_s, 0)} s`],
      ['posted speed limit', def.posted_speed_limit_kmh ? show('speed', def.posted_speed_limit_kmh, 0) : 'not given (lowest free-flow speed)'],
      ['stored', fmtDate(c.created_at)],
      ['id', h('code', c.id)],
    ])));

  const scenPanel = h('section.panel', { 'aria-labelledby': 'scen-h' }, h('h2#scen-h', 'Scenarios on this corridor'));
  scenPanel.append(sortableTable({
    rows: scenarios,
    empty: 'No scenario yet: upload the demand and boundary series below.',
    sort: { key: 'created_at', dir: 'descending' },
    columns: [
      { key: 'name', label: 'name', header: true },
      { key: 'steps', label: 'steps', num: true },
      { key: 'duration', label: 'period', num: true, value: (r) => r.steps * r.step_s, render: (r) => `${fmt(r.steps * r.step_s / 60, 0)} min` },
      { key: 'source', label: 'source' },
      { key: 'created_at', label: 'stored', render: (r) => fmtDate(r.created_at) },
      { key: 'go', label: '', sortable: false, render: (r) => [h('a.button.secondary', { href: `#/new?corridor=${c.id}&scenario=${r.id}` }, 'Analyse'), ' ', h('a.button.secondary', { href: `#/scenarios/${r.id}/plan`, dataset: { action: 'plan' } }, 'Evaluate a plan')] },
    ],
  }));
  // scenario upload
  const fid = newId('series');
  const fileInput = h('input', { type: 'file', id: fid, name: 'file', accept: '.json,application/json' });
  const status = h('div', { 'aria-live': 'polite' });
  const form = h('form', { novalidate: true },
    h('h3', 'Add a scenario'),
    h('div.field', h('label', { for: fid }, 'Series file (JSON)'), fileInput,
      h('div.hint', 'steps, demand_veh_h (one per step), downstream ("free" or a density per step), on_ramps, off_ramps, name.')),
    h('button', { type: 'submit' }, 'Upload scenario'), status);
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clear(status);
    if (!fileInput.files.length) { status.append(errorBox('Choose a file first.', [])); return; }
    const fd = new FormData();
    fd.append('file', fileInput.files[0], fileInput.files[0].name);
    try {
      const sc = await upload(`corridors/${c.id}/scenarios`, fd, { signal: ctx.signal });
      status.append(h('div.msg.ok', { role: 'status' }, `Stored scenario ${sc.name}.`,
        (sc.warnings || []).length ? h('ul', sc.warnings.map((w) => h('li', w))) : ''));
      setTimeout(() => ctx.rerender(), 800);
    } catch (e) {
      if (e.name === 'AbortError') return;
      fileInput.setAttribute('aria-invalid', 'true');
      status.append(errorBox('The service refused the scenario:', items(e)));
    }
  });
  scenPanel.append(form);
  scenPanel.append(observedForm({
    path: `corridors/${c.id}/scenarios`, title: 'Add an observed day', button: 'Upload observed day', signal: ctx.signal,
    onStored: async (sc, box) => {
      box.append(h('div.msg.ok', { role: 'status' }, `Stored observed scenario ${sc.name} (${sc.steps} steps). `,
        h('a', { href: `#/new?corridor=${c.id}&scenario=${sc.id}` }, 'Analyse it'),
        (sc.warnings || []).length ? h('ul', sc.warnings.map((w) => h('li', w))) : ''));
      setTimeout(() => ctx.rerender(), 1500);
    },
  }));
  grid.append(scenPanel);
  root.append(grid);
  root.append(h('section.panel', segmentTable(def)));
  return { onUnits: () => ctx.rerender() };
}
