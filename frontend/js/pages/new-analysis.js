// New analysis: a stored scenario or the built-in synthetic bottleneck, options with their defaults
// and units, submit (202) and go to the analysis page (progress, then the result).

import { h, clear, newId, announce } from '../dom.js';
import { get, post } from '../api.js';
import { conv, unconv, unit, fmt } from '../units.js';
import { items, markFields, errorBox } from '../errors.js';
import { go } from '../app.js';

/** an input bound to an API path; kind = a unit kind for values converted at the edge */
export function field({ name, label, type = 'number', value = '', placeholder = '', hint = '', kind = null, min, max, step, required = false, options = null, unitText = '' }) {
  const id = newId(name.replace(/\W/g, '-'));
  let input;
  if (options) {
    input = h('select', { id, name }, options.map(([v, t]) => h('option', { value: v, selected: String(v) === String(value) }, t)));
  } else {
    input = h('input', { id, name, type, placeholder, min, max, step, required, inputmode: type === 'number' ? 'decimal' : null });
    if (value !== '' && value !== null && value !== undefined) input.value = kind ? String(round(conv(kind, value))) : String(value);
  }
  if (kind) {
    input.dataset.kind = kind;
    if (value !== '' && value !== null && value !== undefined) input.dataset.metric = String(value);
    input.addEventListener('input', () => {
      input.dataset.metric = input.value === '' ? '' : String(unconv(kind, Number(input.value)));
    });
  }
  const unitEl = kind ? h('span.unit', { dataset: { unit: kind } }, ` (${unit(kind)})`) : (unitText ? h('span.unit', ` (${unitText})`) : '');
  const hintId = `${id}-hint`;
  if (hint) input.setAttribute('aria-describedby', hintId);
  return h('div.field', h('label', { for: id }, label, unitEl), input, hint ? h('div.hint', { id: hintId }, hint) : null);
}

const round = (v) => Math.round(v * 100) / 100;

/** re-express the unit-bound inputs of `root` in the current units */
export function refreshUnits(root) {
  for (const el of root.querySelectorAll('[data-unit]')) el.textContent = ` (${unit(el.dataset.unit)})`;
  for (const input of root.querySelectorAll('input[data-kind]')) {
    if (input.dataset.metric !== undefined && input.dataset.metric !== '') input.value = String(round(conv(input.dataset.kind, Number(input.dataset.metric))));
    if (input.dataset.placeholderMetric) input.placeholder = `${fmt(conv(input.dataset.kind, Number(input.dataset.placeholderMetric)), 0)}`;
  }
  for (const el of root.querySelectorAll('[data-metric-text]')) el.textContent = el.dataset.metricText && renderMetricText(el);
}
function renderMetricText(el) {
  return `${fmt(conv(el.dataset.kind, Number(el.dataset.metricText)), Number(el.dataset.digits || 0))} ${unit(el.dataset.kind)}`;
}
export function metricText(kind, v, digits = 0) {
  const el = h('span', { dataset: { kind, metricText: String(v), digits: String(digits) } });
  el.textContent = renderMetricText(el);
  return el;
}

/** number value of an input in metric units, or undefined when blank */
function valueOf(form, name) {
  const el = form.elements.namedItem(name);
  if (!el || el.disabled) return undefined;
  if (el.tagName === 'SELECT') return el.value;
  if (el.value.trim() === '') return undefined;
  if (el.type !== 'number') return el.value.trim();
  const n = Number(el.value);
  if (!Number.isFinite(n)) return el.value; // let the service name it
  return el.dataset.kind ? Number(el.dataset.metric) : n;
}

export function optionsFieldset(prefix = 'options') {
  const p = (n) => `${prefix}.${n}`;
  const speedHint = (what) => `${what}; blank = no bound`;
  return [
    h('fieldset', h('legend', 'MPC horizons and solver'),
      h('div.fields',
        field({ name: p('backend'), label: 'Optimizer backend', options: [['casadi', 'CasADi + IPOPT (default)'], ['pyomo', 'Pyomo + IPOPT']], value: 'casadi' }),
        field({ name: p('np'), label: 'Prediction horizon Np', unitText: 'steps', placeholder: '40', min: 1, max: 400, step: 1, hint: 'default 40 steps (2H with a hold length H)' }),
        field({ name: p('nc'), label: 'Control horizon Nc', unitText: 'steps', placeholder: '5', min: 1, max: 400, step: 1, hint: 'default 5 steps (H with a hold length); Nc ≤ Np' }),
        field({ name: p('starts'), label: 'Starts per window', placeholder: '1', min: 1, max: 10, step: 1, hint: 'default 1; more starts keep the best solve' }),
        field({ name: p('max_iter'), label: 'IPOPT iterations per window', placeholder: '40000', min: 1, step: 1, hint: 'default 40 000' }),
        field({ name: p('max_cpu_s'), label: 'CPU time per window', unitText: 's', placeholder: '180', min: 1, step: 1, hint: 'default 180 s' }),
        field({ name: p('max_total_s'), label: 'Wall-time budget', unitText: 's', placeholder: 'none', min: 1, step: 1, hint: 'default none' }))),
    h('fieldset', h('legend', 'Operational constraints'),
      h('div.fields',
        field({ name: p('constraints.hold_steps'), label: 'Hold length H', unitText: 'steps', placeholder: 'none', min: 1, step: 1, hint: 'a limit stays constant for H steps; default none' }),
        field({ name: p('constraints.min_speed_limit_kmh'), label: 'Lowest speed limit', kind: 'speed', placeholder: '0', min: 0, step: 1, hint: 'default 0' }),
        field({ name: p('constraints.max_spatial_step_kmh'), label: 'Largest change between adjacent segments', kind: 'speed', placeholder: 'none', min: 0, step: 1, hint: speedHint('|u(l) − u(l+1)|') }),
        field({ name: p('constraints.max_temporal_step_kmh'), label: 'Largest change per step', kind: 'speed', placeholder: 'none', min: 0, step: 1, hint: speedHint('|u(t) − u(t+1)|') }))),
  ];
}

/** the options object of the form (only the fields given; the service fills the defaults) */
export function readOptions(form, prefix = 'options') {
  const o = {};
  const c = {};
  for (const k of ['backend', 'np', 'nc', 'starts', 'max_iter', 'max_cpu_s', 'max_total_s']) {
    const v = valueOf(form, `${prefix}.${k}`);
    if (v !== undefined) o[k] = v;
  }
  for (const k of ['hold_steps', 'min_speed_limit_kmh', 'max_spatial_step_kmh', 'max_temporal_step_kmh']) {
    const v = valueOf(form, `${prefix}.constraints.${k}`);
    if (v !== undefined) c[k] = typeof v === 'number' && k !== 'hold_steps' ? Math.round(v * 1000) / 1000 : v;
  }
  if (Object.keys(c).length) o.constraints = c;
  return o;
}

export async function render(root, ctx) {
  ctx.setTitle('New analysis');
  root.append(h('h1', 'New analysis'));
  const corridors = await get('corridors', { signal: ctx.signal, query: { limit: 1000 } });
  const wantCorridor = ctx.query.corridor || '';
  const wantScenario = ctx.query.scenario || '';
  const useStored = Boolean(wantCorridor || wantScenario) && corridors.length > 0;

  const form = h('form', { novalidate: true, 'aria-describedby': 'new-hint' });
  const srcBuiltin = h('input', { type: 'radio', name: 'source', value: 'builtin', id: 'src-builtin', checked: !useStored });
  const srcStored = h('input', { type: 'radio', name: 'source', value: 'stored', id: 'src-stored', checked: useStored, disabled: corridors.length === 0 });

  const builtinBox = h('div.fields',
    field({ name: 'peak_demand_veh_h', label: 'Peak demand', unitText: 'veh/h', value: 5500, min: 0, max: 20000, step: 50, hint: 'upstream demand during the 30-minute peak (4000 veh/h outside it)' }),
    field({ name: 'steps', label: 'Period', unitText: 'steps of 10 s', placeholder: '720', min: 1, max: 720, step: 1, hint: 'default 720 steps = 2 h; fewer steps give a quick look' }));
  const builtinInfo = h('p.hint', 'Case Study I of the paper: 25 segments of ', metricText('length', 0.4, 2), ', 4 lanes dropping to 2 for the last 5; speed limits on the last 15 segments; free-flow speed ', metricText('speed', 120, 0), '.');

  const corridorSel = h('select', { id: 'corridor-sel', name: 'corridor_id' },
    corridors.length ? corridors.map((c) => h('option', { value: c.id, selected: c.id === wantCorridor }, `${c.name} (${c.n_segments} segments)`)) : h('option', { value: '' }, 'no corridors stored'));
  const scenarioSel = h('select', { id: 'scenario-sel', name: 'scenario_id' });
  const scenarioNote = h('div.hint', { id: 'scenario-note' });
  async function loadScenarios() {
    clear(scenarioSel);
    clear(scenarioNote);
    if (!corridorSel.value) return;
    const list = await get(`corridors/${corridorSel.value}/scenarios`, { signal: ctx.signal });
    if (!list.length) {
      scenarioSel.append(h('option', { value: '' }, 'no scenarios on this corridor'));
      scenarioNote.append('Add a scenario (its demand series) on the ', h('a', { href: `#/corridors/${corridorSel.value}` }, 'corridor page'), '.');
      return;
    }
    for (const s of list) scenarioSel.append(h('option', { value: s.id, selected: s.id === wantScenario }, `${s.name} · ${s.steps} steps of ${fmt(s.step_s, 0)} s`));
  }
  corridorSel.addEventListener('change', loadScenarios);
  const storedBox = h('div.fields',
    h('div.field', h('label', { for: 'corridor-sel' }, 'Corridor'), corridorSel),
    h('div.field', h('label', { for: 'scenario-sel' }, 'Scenario'), scenarioSel, scenarioNote));

  function syncSource() {
    const builtin = srcBuiltin.checked;
    builtinBox.hidden = !builtin;
    builtinInfo.hidden = !builtin;
    storedBox.hidden = builtin;
    for (const el of builtinBox.querySelectorAll('input')) el.disabled = !builtin;
    for (const el of storedBox.querySelectorAll('select')) el.disabled = builtin;
  }
  srcBuiltin.addEventListener('change', syncSource);
  srcStored.addEventListener('change', syncSource);

  const status = h('div', { 'aria-live': 'polite' });
  const submit = h('button', { type: 'submit' }, 'Start analysis');
  form.append(
    h('p#new-hint.hint', 'The analysis runs as a job: you can leave this page and come back to it from Analyses.'),
    h('fieldset', h('legend', 'What to analyse'),
      h('label.choice', { for: 'src-builtin' }, srcBuiltin, 'Built-in synthetic bottleneck'),
      h('label.choice', { for: 'src-stored' }, srcStored, 'A stored scenario', corridors.length ? '' : h('span.hint', ' (none stored yet)')),
      builtinInfo, builtinBox, storedBox),
    ...optionsFieldset(),
    h('div.fields', field({ name: 'label', label: 'Label', type: 'text', placeholder: 'the scenario name', hint: 'shown in the portfolio' })),
    h('div.row', submit),
    status);

  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clear(status);
    markFields(form, []);
    const body = { options: readOptions(form) };
    if (srcBuiltin.checked) {
      body.builtin = 'synthetic-bottleneck';
      const peak = valueOf(form, 'peak_demand_veh_h');
      const steps = valueOf(form, 'steps');
      if (peak !== undefined) body.peak_demand_veh_h = peak;
      if (steps !== undefined) body.steps = steps;
    } else {
      body.scenario_id = scenarioSel.value || null;
      if (!body.scenario_id) {
        status.append(errorBox('Choose a scenario (or the built-in synthetic bottleneck).', []));
        return;
      }
    }
    const label = valueOf(form, 'label');
    if (label) body.label = label;
    submit.disabled = true;
    try {
      const a = await post('analyses', body, { signal: ctx.signal });
      announce('Analysis queued');
      go(`#/analyses/${a.id}`);
    } catch (e) {
      if (e.name === 'AbortError') return;
      const rest = markFields(form, items(e));
      status.append(errorBox('The service refused the analysis:', rest.length ? rest : items(e)));
    } finally {
      submit.disabled = false;
    }
  });

  root.append(h('section.panel', form));
  syncSource();
  if (corridors.length) await loadScenarios();
  return { onUnits: () => refreshUnits(root) };
}
