// One analysis: while it runs, a progress bar (windows done / total, time left) and a cancel button;
// once it succeeded, the result: headline numbers, time-space diagrams, the speed-limit field and
// downloads. And the list of all analyses.

import { h, clear, fmtDate, fmtDuration, announce, download, badge } from '../dom.js';
import { get, post, figure, TERMINAL, ApiError } from '../api.js';
import { fmt, describeKey, units, unit, show } from '../units.js';
import { loadFigure } from '../components/plots.js';
import { comparisonPanel } from '../components/comparison.js';
import { sortableTable, kv } from '../components/table.js';
import { schematic, describe } from '../components/schematic.js';
import { HEADLINE, headlineValue } from '../components/headline.js';
import { bandText, rangePanel } from '../components/cc-range.js';
import { fitReportPanel } from '../components/fit-report.js';
import { emissionsPanel, boundPanel, candidatesPanel, rampPanel, hasRamps, interventionsText, figureLabel } from '../components/interventions.js';
import { loadMeta } from '../meta.js';
import { screenBadge, screenNote, isScreen } from '../components/screen.js';

// ---- the headline numbers ----

function cards(summary, band) {
  return h('div.cards', { role: 'list', 'aria-label': 'Headline figures' }, HEADLINE.map((it) => {
    const v = headlineValue(summary, it);
    const cc = it.key === 'controllable_congestion';
    return h('div.card', { role: 'listitem', class: it.primary ? 'primary' : '', dataset: { metric: it.key } },
      h('div.k', it.label, cc ? screenBadge(summary, 'screen-note') : null),
      h('div.v', v === undefined ? '–' : fmt(v, it.digits), h('span.u', it.unit)),
      band && it.key === 'controllable_congestion' ? h('div.d.band', { dataset: { testid: 'cc-band' } }, bandText(band)) : null,
      it.note ? h('div.d', it.note) : null);
  }));
}

/** summary -> [[label, value, unit, key]] in the current units (nested objects flattened) */
export function summaryRows(summary, prefix = '') {
  const out = [];
  for (const [k, v] of Object.entries(summary || {})) {
    const path = prefix ? `${prefix}.${k}` : k;
    if (v && typeof v === 'object' && !Array.isArray(v)) out.push(...summaryRows(v, path));
    else if (Array.isArray(v)) {
      if (v.length && v.every((x) => typeof x !== 'object')) out.push([path.replace(/_/g, ' '), v.join(' '), '', path]);
    } else {
      const d = describeKey(k, v);
      if (!d) continue;
      const label = prefix ? `${prefix.replace(/[._]/g, ' ')}: ${d.label}` : d.label;
      out.push([label, d.numeric ? d.value : v, d.unit, path]);
    }
  }
  return out;
}

const MPC_KEYS = new Set(['windows', 'windows_failed', 'windows_unconverged', 'windows_kept_start', 'kept_start_gap_max', 'windows_fallback', 'windows_free_flow', 'iterations_median', 'iterations_max',
  'window_seconds_median', 'window_seconds_max', 'active_limit_share', 'backend', 'np', 'nc', 'starts', 'steps', 'step_s', 'wall_s',
  'fidelity', 'screen_error_points', 'screen_error_basis']);
const LABELS = {
  uncontrolled_tts_veh_h: 'total time spent, no control', controlled_tts_veh_h: 'total time spent, with speed limits',
  freeflow_tts_veh_h: 'total time spent at free flow', uncontrolled_delay_veh_h: 'delay, no control',
  controlled_delay_veh_h: 'delay, with speed limits', controllable_congestion: 'controllable congestion',
  delay_per_vehicle_min: 'delay per vehicle, no control', tt_reduced_per_vehicle_min: 'travel time saved per vehicle',
  vehicles: 'vehicles served', congested: 'congested', windows: 'MPC windows', windows_failed: 'windows where no solve beat its start plan', windows_unconverged: 'windows without a converged plan',
  windows_kept_start: 'windows that kept their start plan (converged, no better)', kept_start_gap_max: 'largest excess of a converged optimum over its kept start (relative)',
  windows_fallback: 'windows that needed a second start', windows_free_flow: 'windows in free flow without control (not solved)',
  iterations_median: 'IPOPT iterations, median (windows solved)', iterations_max: 'IPOPT iterations, most',
  window_seconds_median: 'solve time per window, median', window_seconds_max: 'solve time per window, longest',
  active_limit_share: 'share of limits below the maximum', backend: 'optimizer backend', np: 'prediction horizon Np', nc: 'control horizon Nc',
  starts: 'starts per window', steps: 'steps', step_s: 'time step', wall_s: 'wall time of the analysis',
  fidelity: 'fidelity (full MPC or screen)', screen_error_points: 'stated error of the screen (CC, points)', screen_error_basis: 'basis of the stated error',
  'constraints.hold_steps': 'hold length H (steps)', 'constraints.min_speed_limit_kmh': 'lowest speed limit',
  'constraints.max_spatial_step_kmh': 'largest change between adjacent segments', 'constraints.max_temporal_step_kmh': 'largest change per step',
};

/** an analysis of an observed day: its result carries the observed fields' planner metrics */
export function isObserved(summary) {
  return Boolean(summary && summary.planner_metrics && summary.planner_metrics.observed);
}

function fmtValue(v) {
  if (v === null || v === undefined || v === 'null') return 'none';
  if (typeof v === 'boolean') return v ? 'yes' : 'no';
  if (typeof v !== 'number') return String(v);
  if (Number.isInteger(v)) return fmt(v, 0);
  const a = Math.abs(v);
  return fmt(v, a >= 1000 ? 0 : a >= 10 ? 1 : a >= 1 ? 2 : 3);
}

function csvCell(v) {
  const s = v === null || v === undefined ? '' : String(v);
  return /[",\n]/.test(s) ? `"${s.replace(/"/g, '""')}"` : s;
}

export function resultCsv(a) {
  const lines = [`# ccong analysis ${a.id}: ${a.label}`, `# units: ${units() === 'us' ? 'US customary' : 'metric'}`, 'quantity,value,unit,key'];
  for (const [label, value, u, key] of summaryRows(a.result)) lines.push([label, value, u, key].map(csvCell).join(','));
  const windows = a.result && Array.isArray(a.result.windows) ? a.result.windows : null;
  if (windows && windows.length && typeof windows[0] === 'object') {
    const cols = [...new Set(windows.flatMap((w) => Object.keys(w).filter((k) => typeof w[k] !== 'object' || w[k] === null)))];
    lines.push('', '# MPC windows', cols.join(','));
    for (const w of windows) lines.push(cols.map((c) => csvCell(w[c])).join(','));
  }
  return `${lines.join('\n')}\n`;
}

// ---- planner metrics: observed (an analysis of an observed day), without and with control ----

const PLANNER_TAGS = [['observed', 'observed'], ['uncontrolled', 'no control'], ['controlled', 'with speed limits']];
const PLANNER_LABELS = {
  vht_veh_h: 'vehicle hours travelled (VHT)', vkt_veh_km: 'vehicle distance travelled', free_flow_time_veh_h: 'time at free flow',
  delay_veh_h: 'delay', travel_time_index: 'travel time index', mean_speed_kmh: 'mean speed', phed_threshold_kmh: 'excessive-delay speed threshold',
  posted_speed_limit_kmh: 'posted speed limit', excessive_delay_veh_h: 'excessive delay', phed_person_h: 'person hours of excessive delay (PHED)',
  vehicle_occupancy: 'vehicle occupancy', period_h: 'period',
};

/** A table: one row per planner metric, one column per field (observed, no control, with limits). */
export function plannerTable(pm) {
  const tags = PLANNER_TAGS.filter(([t]) => pm && pm[t] && typeof pm[t] === 'object');
  if (!tags.length) return null;
  // a US twin (vmt_veh_mi, phed_threshold_mph) is left out: its metric key converts with the units switch
  const keys = [...new Set(tags.flatMap(([t]) => Object.keys(pm[t])))].filter((k) => !/_(mi|mph)$/.test(k));
  const rows = [];
  for (const key of keys) {
    const cells = tags.map(([t]) => describeKey(key, pm[t][key]));
    if (cells.some((d) => d === null)) continue;
    const shown = cells.find((d) => d.numeric) || cells[0];
    rows.push(h('tr', { dataset: { key: `planner_metrics.${key}` } },
      h('th', { scope: 'row' }, PLANNER_LABELS[key] || shown.label),
      cells.map((d, i) => h('td.num', { dataset: { tag: tags[i][0] } }, d.numeric ? fmtValue(d.value) : '–')),
      h('td', shown.unit || (key.endsWith('_h') ? 'h' : ''))));
  }
  return h('div.table-wrap', h('table.compact', { dataset: { testid: 'planner-metrics' } },
    h('caption', tags[0][0] === 'observed' ? 'Planner metrics: the observed day and the model without and with speed limits' : 'Planner metrics without and with speed limits'),
    h('thead', h('tr', h('th', { scope: 'col' }, 'metric'), tags.map(([, label]) => h('th.num', { scope: 'col' }, label)), h('th', { scope: 'col' }, 'unit'))),
    h('tbody', rows)));
}

// ---- progress ----

function progressView(a) {
  const p = a.progress || {};
  const total = p.windows_total || 0;
  const done = p.windows_done || 0;
  const bar = h('progress', { max: total || 1, value: total ? done : 0, 'aria-labelledby': 'prog-label', 'aria-describedby': 'prog-stats', dataset: { testid: 'progress' } });
  if (!total) bar.removeAttribute('value'); // indeterminate until the job knows its windows
  const pctText = total ? `${Math.round((100 * done) / total)} %` : '';
  return h('div.progress',
    h('div#prog-label', h('strong', a.status === 'queued' ? 'Waiting for a worker…' : 'Running the MPC, window by window'), pctText ? ` · ${pctText}` : ''),
    bar,
    h('div#prog-stats.stats',
      h('span', { dataset: { testid: 'windows' } }, `windows ${done} / ${total || '?'}`),
      h('span', `elapsed ${fmtDuration(p.elapsed_s)}`),
      h('span', `time left ${p.eta_s === null || p.eta_s === undefined ? '–' : `about ${fmtDuration(p.eta_s)}`}`),
      a.attempts > 1 ? h('span', `attempt ${a.attempts} of ${a.max_attempts}`) : null));
}

// ---- the page ----

export async function detail(root, ctx) {
  const [id] = ctx.params;
  let [a] = await Promise.all([get(`analyses/${id}`, { signal: ctx.signal }), loadMeta()]);
  ctx.setTitle(a.label);
  const head = h('div');
  const body = h('div');
  root.append(h('p.crumbs', h('a', { href: '#/analyses' }, 'Analyses'), ' / '), head, body);
  let lastStatus = null;
  let lastDone = -1;
  let lastAnnounced = 0;
  let scenario = null;

  function drawHead() {
    clear(head);
    head.append(h('div.row', h('h1', a.label), badge(a.status), h('span.spacer'),
      a.sweep_id ? h('a', { href: `#/sweeps/${a.sweep_id}` }, 'its sweep') : null));
    const o = a.options || {};
    const cons = o.constraints || {};
    const parts = [`${o.backend || 'casadi'}`, `Np ${o.np ?? 'default'}`, `Nc ${o.nc ?? 'default'}`];
    if (o.fidelity === 'screen') parts.unshift('screen (faster estimate)');
    if (o.interventions && o.interventions.join() !== 'vsl') parts.push(interventionsText(o.interventions));
    if (o.measure && o.measure !== 'tts') parts.push(`minimising ${o.measure.toUpperCase()}`);
    if (o.bound === 'full-horizon') parts.push('full-horizon bound');
    if (cons.hold_steps) parts.push(`hold ${cons.hold_steps} steps`);
    if (cons.min_speed_limit_kmh) parts.push(`limits ≥ ${show('speed', cons.min_speed_limit_kmh, 0)}`);
    if (cons.max_spatial_step_kmh !== null && cons.max_spatial_step_kmh !== undefined) parts.push(`spatial step ≤ ${show('speed', cons.max_spatial_step_kmh, 0)}`);
    if (cons.max_temporal_step_kmh !== null && cons.max_temporal_step_kmh !== undefined) parts.push(`temporal step ≤ ${show('speed', cons.max_temporal_step_kmh, 0)}`);
    head.append(h('p.muted', `options: ${parts.join(' · ')} · submitted ${fmtDate(a.created_at)}`));
  }

  async function drawRunning() {
    if (lastStatus !== a.status) {
      clear(body);
      const cancel = h('button.danger', { type: 'button', disabled: a.cancel_requested }, a.cancel_requested ? 'Cancel requested' : 'Cancel analysis');
      cancel.addEventListener('click', async () => {
        cancel.disabled = true;
        try {
          a = await post(`analyses/${id}/cancel`, {}, { signal: ctx.signal });
          cancel.textContent = 'Cancel requested';
          announce(a.status === 'cancelled' ? 'Analysis cancelled' : 'Cancel requested: the analysis stops at its next window');
          await update();
        } catch (e) {
          if (e.name !== 'AbortError') body.append(h('div.msg.error', { role: 'alert' }, e.message));
        }
      });
      body.append(h('section.panel', { 'aria-labelledby': 'prog-h' }, h('h2#prog-h', 'Progress'),
        h('div#prog-box'), h('div.row', cancel, h('span.hint', 'A running analysis stops at its next MPC window.'))));
    }
    const box = body.querySelector('#prog-box');
    clear(box);
    box.append(progressView(a));
    if (a.cancel_requested) box.append(h('div.msg.warn', 'Cancel requested: the analysis stops at its next window.'));
    const done = (a.progress || {}).windows_done || 0;
    // announce progress to screen readers at most every 8 s (and at the start), not at every window
    const now = Date.now();
    if (done !== lastDone && (lastDone < 0 || now - lastAnnounced > 8000)) {
      const p = a.progress || {};
      announce(`${done} of ${p.windows_total || '?'} windows done${p.eta_s ? `, about ${fmtDuration(p.eta_s)} left` : ''}`);
      lastAnnounced = now;
    }
    lastDone = done;
  }

  async function drawResult() {
    clear(body);
    const s = a.result || {};
    const fit = fitReportPanel(scenario && scenario.observed && scenario.observed.fit_report);
    if (fit) body.append(fit);
    // issue 29: the range over the calibration ensemble, from a study day's own summary or the member's sweep
    const sweep = a.sweep_id && !s.controllable_congestion_range ? await get(`sweeps/${a.sweep_id}`, { signal: ctx.signal }) : null;
    const band = s.controllable_congestion_range || (sweep && sweep.controllable_congestion_range);
    body.append(cards(s, band));
    if (isScreen(s)) body.append(screenNote(s, 'screen-note'));
    if (band) body.append(rangePanel(band));
    if (Array.isArray(s.warnings) && s.warnings.length) {
      body.append(h('div.msg.warn', { role: 'note' }, h('strong', 'Notes on this result'), h('ul', s.warnings.map((w) => h('li', w)))));
    }
    const comparison = comparisonPanel(s);
    if (comparison) body.append(comparison);
    // issue 13: every measure of both runs, and how good the bound is
    const emissions = emissionsPanel(s);
    const boundReport = boundPanel(s);
    if (emissions || boundReport) body.append(h('div.grid', emissions, boundReport));
    const candidates = candidatesPanel(s);
    if (candidates) body.append(candidates);
    body.append(h('p', h('a', { href: `#/scenarios/${a.scenario_id}/plan?analysis=${a.id}`, dataset: { action: 'plan' } },
      "Evaluate an agency's own plan against this result")));
    const observed = isObserved(s);
    const tsPanel = h('section.panel', { 'aria-labelledby': 'ts-h' },
      h('h2#ts-h', observed ? 'Time-space diagrams: speed observed, without and with control' : 'Time-space diagrams: speed without and with control'),
      h('p.hint', `Time on the horizontal axis, distance (${unit('length')}, direction of travel upward) on the vertical; speed as colour on one scale, red = slow.`,
        observed ? ' The first panel is the observed day the scenario was built from.' : ''),
      h('div.figure.tall', { dataset: { figure: 'time-space', observed: observed ? 'true' : 'false' } }));
    const slPanel = hasRamps(s) // the metering-rate field beside the speed-limit field (figure control-fields)
      ? h('section.panel', { 'aria-labelledby': 'sl-h' },
        h('h2#sl-h', `Controls applied: ${interventionsText(s.interventions)}`), h('div.figure', { dataset: { figure: 'control-fields' } }))
      : h('section.panel', { 'aria-labelledby': 'sl-h' },
        h('h2#sl-h', 'Speed limits applied'), h('div.figure', { dataset: { figure: 'speed-limits' } }));
    body.append(tsPanel, slPanel);
    const ramps = rampPanel(s);
    if (ramps) body.append(ramps);

    const dl = h('div.row',
      h('button.secondary', { type: 'button', onclick: () => download(`ccong-${a.id}.json`, JSON.stringify(a, null, 2), 'application/json') }, 'Download JSON'),
      h('button.secondary', { type: 'button', onclick: () => download(`ccong-${a.id}-${units()}.csv`, resultCsv(a), 'text/csv') }, `Download CSV (${units() === 'us' ? 'US units' : 'metric'})`));
    const rows = summaryRows(s).filter(([, v, , key]) => key !== 'scenario' && !key.startsWith('warnings'));
    const groups = [
      ['Congestion', rows.filter(([, , , k]) => !MPC_KEYS.has(k) && !k.startsWith('constraints.') && !k.startsWith('planner_metrics.') && !k.startsWith('controllers.') && !k.startsWith('measures.') && !k.startsWith('bound.'))],
      ['MPC run', rows.filter(([, , , k]) => MPC_KEYS.has(k))],
      ['Operational constraints', rows.filter(([, , , k]) => k.startsWith('constraints.'))],
    ];
    const grid = h('div.grid');
    const allPanel = h('section.panel', { 'aria-labelledby': 'all-h' }, h('h2#all-h', 'All figures of the result'), dl);
    for (const [title, list0] of groups) {
      if (!list0.length) continue;
      allPanel.append(h('div.table-wrap', h('table.compact', h('caption', title),
        h('thead', h('tr', h('th', { scope: 'col' }, 'quantity'), h('th.num', { scope: 'col' }, 'value'), h('th', { scope: 'col' }, 'unit'))),
        h('tbody', list0.map(([label, value, u, key]) => h('tr', { dataset: { key } },
          h('th', { scope: 'row' }, LABELS[key] || label),
          h('td.num', fmtValue(value)),
          h('td', u)))))));
    }
    const planner = plannerTable(s.planner_metrics);
    if (planner) allPanel.append(planner);
    grid.append(allPanel);
    const corridorPanel = h('section.panel', { 'aria-labelledby': 'cor-h' }, h('h2#cor-h', 'Corridor'));
    grid.append(corridorPanel);
    body.append(grid);
    if (scenario) {
      const sc = scenario.scenario;
      corridorPanel.append(h('div.schematic', schematic(sc, { on_ramps: sc.on_ramps || [], off_ramps: sc.off_ramps || [], known: true })),
        h('p.hint', describe(sc, { on_ramps: sc.on_ramps || [], off_ramps: sc.off_ramps || [], known: true })),
        kv([['scenario', scenario.corridor_id ? h('a', { href: `#/corridors/${scenario.corridor_id}` }, scenario.name) : scenario.name],
          ['period', `${sc.steps} steps of ${fmt(sc.step_s, 0)} s (${fmt((sc.steps * sc.step_s) / 60, 0)} min)`],
          ['peak demand', `${fmt(Math.max(...sc.demand_veh_h), 0)} veh/h`],
          ['posted speed limit', sc.posted_speed_limit_kmh ? show('speed', sc.posted_speed_limit_kmh, 0) : '–']]));
    }
    await drawFigures();
  }

  async function drawFigures() {
    const ts = body.querySelector('[data-figure="time-space"]');
    const sl = body.querySelector('[data-figure="speed-limits"]');
    await Promise.all([
      ts && loadFigure(ts, () => figure(`analyses/${id}/figures/time-space`, { signal: ctx.signal }),
        { label: ts.dataset.observed === 'true' ? 'Time-space diagrams of speed: observed, without and with control' : 'Time-space diagrams of speed without and with control' }),
      sl && loadFigure(sl, () => figure(`analyses/${id}/figures/speed-limits`, { signal: ctx.signal }), { label: 'Speed limits applied in the control zone' }),
      ...['control-fields', 'ramp-queues'].map((name) => body.querySelector(`[data-figure="${name}"]`)).filter(Boolean)
        .map((el) => loadFigure(el, () => figure(`analyses/${id}/figures/${el.dataset.figure}`, { signal: ctx.signal }), { label: figureLabel(el.dataset.figure) })),
    ]);
  }

  function drawEnded() {
    clear(body);
    if (a.status === 'failed') {
      body.append(h('div.msg.error', { role: 'alert' }, h('strong', 'The analysis failed. '), a.error || 'no reason given',
        h('p', h('a', { href: '#/new' }, 'Start a new analysis'), ' with other options.')));
    } else {
      body.append(h('div.msg.warn', { role: 'status' }, h('strong', 'Cancelled. '),
        `It stopped after ${(a.progress || {}).windows_done || 0} of ${(a.progress || {}).windows_total || '?'} windows. `,
        h('a', { href: '#/new' }, 'Start a new analysis'), '.'));
    }
  }

  async function update() {
    drawHead();
    if (a.status === 'succeeded') {
      if (lastStatus !== 'succeeded') {
        if (!scenario) {
          try { scenario = await get(`scenarios/${a.scenario_id}`, { signal: ctx.signal }); } catch (e) { if (e.name === 'AbortError') throw e; }
        }
        if (lastStatus) announce('Analysis finished: the result is shown');
        await drawResult();
      }
    } else if (TERMINAL.has(a.status)) {
      if (lastStatus !== a.status) { drawEnded(); announce(`Analysis ${a.status}`); }
    } else {
      await drawRunning();
    }
    lastStatus = a.status;
  }

  await update();
  if (!TERMINAL.has(a.status)) {
    ctx.every(500, async () => {
      try {
        a = await get(`analyses/${id}`, { signal: ctx.signal });
      } catch (e) {
        if (e instanceof ApiError && e.status === 0) return true; // the service restarts: keep polling
        throw e;
      }
      await update();
      return !TERMINAL.has(a.status);
    });
  }
  return {
    onUnits: async () => {
      drawHead();
      if (a.status === 'succeeded') { lastStatus = null; await update(); }
    },
  };
}

// ---- all analyses ----

export async function list(root, ctx) {
  ctx.setTitle('Analyses');
  root.append(h('div.row', h('h1', 'Analyses'), h('span.spacer'), h('a.button', { href: '#/new' }, 'New analysis')));
  const box = h('section.panel');
  root.append(box);
  async function draw() {
    const { items } = await get('analyses', { signal: ctx.signal, query: { limit: 1000 } });
    clear(box);
    box.append(sortableTable({
      caption: `${items.length} analys${items.length === 1 ? 'is' : 'es'}`,
      rows: items,
      sort: { key: 'created_at', dir: 'descending' },
      empty: 'No analyses yet.',
      columns: [
        { key: 'label', label: 'analysis', header: true, render: (r) => h('a', { href: `#/analyses/${r.id}` }, r.label) },
        { key: 'status', label: 'status', render: (r) => badge(r.status) },
        { key: 'progress', label: 'windows', num: true, value: (r) => r.progress.windows_done, render: (r) => `${r.progress.windows_done} / ${r.progress.windows_total ?? '?'}` },
        { key: 'delay', label: 'delay per vehicle (min)', num: true, value: (r) => r.result?.delay_per_vehicle_min, render: (r) => fmt(r.result?.delay_per_vehicle_min, 2) },
        { key: 'cc', label: 'controllable congestion (%)', num: true, value: (r) => r.result?.controllable_congestion, render: (r) => (r.result ? h('span', fmt(r.result.controllable_congestion * 100, 1), screenBadge(r.result)) : '–') },
        { key: 'created_at', label: 'submitted', render: (r) => fmtDate(r.created_at) },
      ],
    }));
    return items.some((r) => !TERMINAL.has(r.status));
  }
  if (await draw()) ctx.every(2000, draw);
}
