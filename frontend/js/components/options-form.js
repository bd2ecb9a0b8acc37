// Form widgets shared by the pages that start analyses and sweeps: an input bound to an API path (with
// its unit converted at the edge), the MPC and constraint options fieldset, and reading them back.

import { h, newId } from '../dom.js';
import { conv, unconv, unit, fmt, units } from '../units.js';
import { meta } from '../meta.js';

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
export function valueOf(form, name) {
  const el = form.elements.namedItem(name);
  if (!el || el.disabled) return undefined;
  if (el.tagName === 'SELECT') return el.value;
  if (el.value.trim() === '') return undefined;
  if (el.type !== 'number') return el.value.trim();
  const n = Number(el.value);
  if (!Number.isFinite(n)) return el.value; // let the service name it
  return el.dataset.kind ? Number(el.dataset.metric) : n;
}

/** the paper's operational constraints (the settings under options.constraints, from GET /meta) */
export const speedLimitSettings = () => meta().constraints.filter((st) => st.options_key === 'constraints');

/** a control's setting (GET /meta) as a form field: its options' path, label, unit, bounds and default */
export function settingField(p, st) {
  const speed = st.unit === 'km/h';
  const byDefault = st.default === null ? 'none' : String(st.default);
  return field({
    name: p(`${st.options_key}.${st.field}`), label: st.label, kind: speed ? 'speed' : null, unitText: speed ? '' : st.unit,
    placeholder: byDefault, min: st.minimum ?? undefined, max: st.maximum ?? undefined, step: 1,
    hint: `${st.help}; default ${byDefault}${st.default === null ? ' (blank = no bound)' : ''}`,
  });
}

/** a fidelity's choice text: "Full MPC (default)", "Screen (faster estimate, stated error ± 0.36 points)" */
export function fidelityText(f, first = false) {
  if (f.error_points === null || f.error_points === undefined) return `${f.label}${first ? ' (default)' : ''}`;
  return `${f.label} (faster estimate, stated error ± ${f.error_points} points)`;
}

/** the choice of options.fidelity (issue 30), its values and stated errors from GET /meta; null without them */
function fidelityFieldset(p) {
  const list = meta().fidelities || [];
  if (!list.length) return null;
  const screened = list.filter((f) => f.error_points !== null && f.error_points !== undefined);
  const hint = [...list.map((f) => `${f.label}: ${f.description}.`), ...screened.map((f) => `Its stated error: ${f.error_basis}.`)].join(' ');
  return h('fieldset', { dataset: { fieldset: 'fidelity' } }, h('legend', 'Fidelity'),
    h('div.fields', field({ name: p('fidelity'), label: 'What to run', options: list.map((f, i) => [f.key, fidelityText(f, i === 0)]), value: list[0].key, hint })));
}

/** the MPC, constraint and controller fieldsets (call after loadMeta: the constraints come from GET /meta) */
export function optionsFieldset(prefix = 'options') {
  const p = (n) => `${prefix}.${n}`;
  return [
    fidelityFieldset(p),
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
      h('div.fields', speedLimitSettings().map((st) => settingField(p, st)))),
    controllersFieldset(p),
  ];
}

// deployable controllers beside the MPC (issue 12): each one's realizable share comes with the result
const CONTROLLER_CHOICES = [['mtfc', 'MTFC: feedback on the bottleneck density'], ['thresholds', 'Speed thresholds (MCS/AZS-like rules)']];

function controllersFieldset(p) {
  return h('fieldset', { dataset: { fieldset: 'controllers' } }, h('legend', 'Deployable controllers (what a standard controller realizes)'),
    h('div.fields',
      CONTROLLER_CHOICES.map(([key, label]) => h('label.check', h('input', { type: 'checkbox', name: p('controllers'), value: key, checked: true }), ` ${label}`)),
      field({ name: p('posting.min_speed_limit_kmh'), label: 'Lowest limit the signs show', kind: 'speed', placeholder: '20', min: 0, step: 1, hint: 'default 20 km/h; limits are posted in 10 km/h (5 mph) steps' }),
      field({ name: p('posting.hold_steps'), label: 'Signs change every', unitText: 'steps', placeholder: '6', min: 1, step: 1, hint: 'default 6 steps' })));
}

/** the options object of the form (only the fields given; the service fills the defaults) */
export function readOptions(form, prefix = 'options') {
  const o = {};
  const c = {};
  for (const k of ['backend', 'np', 'nc', 'starts', 'max_iter', 'max_cpu_s', 'max_total_s']) {
    const v = valueOf(form, `${prefix}.${k}`);
    if (v !== undefined) o[k] = v;
  }
  const fidelity = valueOf(form, `${prefix}.fidelity`);
  if (fidelity && fidelity !== (meta().fidelities || [])[0]?.key) o.fidelity = fidelity; // the default is left to the service
  for (const st of speedLimitSettings()) {
    const v = valueOf(form, `${prefix}.constraints.${st.field}`);
    if (v !== undefined) c[st.field] = typeof v === 'number' && st.type === 'float' ? Math.round(v * 1000) / 1000 : v;
  }
  if (Object.keys(c).length) o.constraints = c;
  const chosen = [...form.querySelectorAll(`input[name="${prefix}.controllers"]:checked`)].map((el) => el.value);
  if (chosen.length) o.controllers = chosen;
  const posting = {};
  for (const k of ['min_speed_limit_kmh', 'hold_steps']) {
    const v = valueOf(form, `${prefix}.posting.${k}`);
    if (v !== undefined) posting[k] = v;
  }
  if (chosen.length && Object.keys(posting).length) o.posting = { ...posting, units: units() };
  else if (chosen.length) o.posting = { units: units() };
  return o;
}
