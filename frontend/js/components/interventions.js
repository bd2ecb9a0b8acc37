// Interventions, measures and the bound (issues 12 and 13): the new-analysis form's fieldset (what to
// control: speed limits and/or ramp metering, the measure to minimise, the full-horizon bound, the
// ramp-metering rules) and the result page's panels (the emissions table, the ramp section, the bound report).

import { h } from '../dom.js';
import { fmt } from '../units.js';
import { field, settingField, valueOf } from './options-form.js';
import { meta, controlOf, measureOf, figureTitle } from '../meta.js';

/** the measures the optimizer may minimise ([key, label], from GET /meta); every result reports them all */
export const measureChoices = () => meta().measures.filter((m) => m.objective).map((m) => [m.key, m.label]);
const measureLabel = (key) => (measureOf(key) || { label: key }).label;
const controllableName = (key) => (key === 'tts' ? 'controllable congestion' : `controllable ${measureLabel(key)}`);

/** does a scenario (its JSON) have a ramp that ramp metering can control? */
export function hasMeterableRamp(scenario) {
  return Boolean(scenario && (scenario.on_ramps || []).some((r) => typeof r.capacity_veh_h === 'number' && r.metered !== false));
}

/**
 * The fieldset "What to control and what to minimise", from GET /meta's controls and measures. Returns
 * {fieldset, setRampMeterable(bool)}: the page says whether the chosen scenario has a meterable ramp; a
 * control posted on ramps is disabled without one, with its hint, and its rules with it. The settings of
 * speed limits (``constraints``, the paper's operational constraints) live in the options fieldset,
 * shared with sweeps; every other control's settings appear here, under its checkbox.
 */
export function interventionsFieldset(prefix = 'options') {
  const p = (n) => `${prefix}.${n}`;
  const kinds = meta().controls.map((c, i) => {
    const box = h('input', { type: 'checkbox', name: p('interventions'), value: c.key, id: `iv-${c.key}`, checked: i === 0, 'aria-describedby': `iv-${c.key}-hint` });
    const hint = h('div.hint', { id: `iv-${c.key}-hint` });
    const own = c.settings.filter((s) => s.options_key !== 'constraints');
    const rules = own.length ? h('div.fields', { dataset: { fieldset: `${c.key}-rules` } }, own.map((st) => settingField(p, st))) : null;
    return { c, box, hint, rules };
  });
  const bound = h('input', { type: 'checkbox', name: p('bound'), value: 'full-horizon', id: 'iv-bound' });
  let meterable = false;
  function sync() {
    for (const { c, box, hint, rules } of kinds) {
      const available = c.axis !== 'ramps' || meterable;
      box.disabled = !available;
      if (!available) box.checked = false;
      hint.textContent = available ? c.enters : `Not available (${c.phrase}): ${c.unavailable}.`;
      if (rules) {
        for (const el of rules.querySelectorAll('input')) el.disabled = !box.checked;
        rules.hidden = !box.checked;
      }
    }
  }
  for (const { box } of kinds) box.addEventListener('change', sync);
  const fieldset = h('fieldset', { dataset: { fieldset: 'interventions' } }, h('legend', 'What to control and what to minimise'),
    h('div.fields',
      h('div.field', { role: 'group', 'aria-labelledby': 'iv-label' }, h('span#iv-label.label', 'Interventions'),
        kinds.map(({ c, box, hint }) => [h('label.check', { for: `iv-${c.key}` }, box, ` ${c.choice}`), hint])),
      field({ name: p('measure'), label: 'Measure to minimise', options: measureChoices(), value: 'tts', hint: 'every result reports all measures of both runs; this one is optimised' }),
      h('div.field', h('label.check', { for: 'iv-bound' }, bound, ' Also compute the full-horizon optimum (slower)'),
        h('div.hint', 'one NLP over the whole period, warm-started from the MPC: the result’s bound report gives the gap'))),
    kinds.map(({ rules }) => rules));
  sync();
  return { fieldset, setRampMeterable(yes) { meterable = Boolean(yes); sync(); } };
}

/** the options the fieldset sets (merged into readOptions' object); nothing for the defaults */
export function readInterventions(form, prefix = 'options') {
  const o = {};
  const chosen = [...form.querySelectorAll(`input[name="${prefix}.interventions"]:checked`)].map((el) => el.value);
  const first = (meta().controls[0] || {}).key;
  if (!(chosen.length === 1 && chosen[0] === first)) o.interventions = chosen;
  const measure = valueOf(form, `${prefix}.measure`);
  if (measure && measure !== 'tts') o.measure = measure;
  if (form.querySelector(`input[name="${prefix}.bound"]:checked`)) o.bound = 'full-horizon';
  for (const c of meta().controls) {
    const own = {};
    for (const s of c.settings.filter((x) => x.options_key !== 'constraints')) {
      const v = valueOf(form, `${prefix}.${s.options_key}.${s.field}`);
      if (v !== undefined) own[s.field] = v;
    }
    if (Object.keys(own).length) o[c.options_key] = own;
  }
  return o;
}

// ---- the result page ----

const num = (v, d = 2) => (typeof v === 'number' && Number.isFinite(v) ? fmt(v, d) : '–');
const pct = (v, d = 1) => (typeof v === 'number' && Number.isFinite(v) ? `${fmt(100 * v, d)} %` : '–');
const digitsOf = (v) => (typeof v !== 'number' ? 2 : Math.abs(v) >= 1000 ? 0 : Math.abs(v) >= 10 ? 1 : Math.abs(v) >= 1 ? 2 : 3);

/** "VSL + RM" */
export function interventionsText(list) {
  return (list && list.length ? list : ['vsl']).map((k) => (controlOf(k) || { short: k }).short).join(' + ');
}

/** The emissions table: each measure without and with control, its floor, its controllable share, its unit. */
export function emissionsPanel(summary) {
  const m = summary && summary.measures;
  if (!m || typeof m !== 'object' || !Object.keys(m).length) return null;
  const optimised = summary.measure || 'tts';
  return h('section.panel', { 'aria-labelledby': 'em-h', dataset: { panel: 'emissions' } },
    h('h2#em-h', 'Emissions, fuel and time spent'),
    h('p.hint', `Every measure of the runs without and with ${interventionsText(summary.interventions)} (VT-macro emissions). `,
      'Floor = the value with every vehicle at free flow; controllable share = 1 − (controlled − floor) / (uncontrolled − floor). ',
      `The optimizer minimised ${measureLabel(optimised)}.`),
    h('div.table-wrap', h('table.compact', { dataset: { testid: 'emissions' } },
      h('caption', 'Measures without and with control'),
      h('thead', h('tr', h('th', { scope: 'col' }, 'measure'), h('th.num', { scope: 'col' }, 'no control'), h('th.num', { scope: 'col' }, 'with control'),
        h('th.num', { scope: 'col' }, 'floor (free flow)'), h('th.num', { scope: 'col' }, 'controllable share'), h('th', { scope: 'col' }, 'unit'))),
      h('tbody', Object.entries(m).map(([key, r]) => h('tr', { dataset: { measure: key }, class: key === optimised ? 'optimised' : '' },
        h('th', { scope: 'row' }, r.label || key, key === optimised ? h('span.badge.optimised', 'optimised') : ''),
        h('td.num', num(r.uncontrolled, digitsOf(r.uncontrolled))), h('td.num', num(r.controlled, digitsOf(r.controlled))),
        h('td.num', num(r.floor, digitsOf(r.floor))), h('td.num', { dataset: { share: key } }, pct(r.controllable)), h('td', r.unit || '')))))));
}

/** The bound report: MPC vs full horizon vs best, the gap in points, whether an IPOPT limit stopped a solve. */
export function boundPanel(summary) {
  const b = summary && summary.bound;
  if (!b || typeof b !== 'object') return null;
  const what = controllableName(b.measure || 'tts');
  const computed = typeof b.full_horizon === 'number';
  const rows = [
    ['mpc', `MPC (receding horizon${b.starts > 1 ? `, best of ${b.starts} starts` : ''})`, pct(b.mpc)],
    ['full_horizon', 'Full-horizon optimum (perfect foresight)', computed ? pct(b.full_horizon) : 'not computed'],
    ['best', 'Best found', pct(b.best)],
    ['gap_pp', 'Gap, best − MPC', typeof b.gap_pp === 'number' ? `${fmt(b.gap_pp, 2)} pp` : '–'],
    ['limit_stopped_a_solve', 'An IPOPT limit stopped a solve', b.limit_stopped_a_solve === true ? 'yes: raise max_iter or max_cpu_s' : b.limit_stopped_a_solve === false ? 'no' : '–'],
    ['upper_bound', 'Certified upper bound', typeof b.upper_bound === 'number' ? pct(b.upper_bound) : 'none'],
  ];
  if (computed && typeof b.full_horizon_wall_s === 'number') rows.splice(2, 0, ['full_horizon_wall_s', 'Full-horizon solve time', `${fmt(b.full_horizon_wall_s, 1)} s`]);
  return h('section.panel', { 'aria-labelledby': 'bound-h', dataset: { panel: 'bound' } },
    h('h2#bound-h', `How good is the bound? (${what})`),
    h('p.hint', computed ? `The full-horizon NLP started from ${b.full_horizon_source || 'the MPC’s plan'}; its limits re-simulated on the exact model.`
      : 'Tick “also compute the full-horizon optimum” on a new analysis for the gap to the perfect-foresight optimum.'),
    h('div.table-wrap', h('table.compact', { dataset: { testid: 'bound' } },
      h('caption', `Bound report: ${what}`),
      h('tbody', rows.map(([key, label, value]) => h('tr', { dataset: { key: `bound.${key}` } }, h('th', { scope: 'row' }, label), h('td.num', value)))))),
    b.upper_bound_note ? h('p.hint', { dataset: { testid: 'upper-bound-note' } }, b.upper_bound_note) : null);
}

/**
 * The MPCs the analysis chose among (summary.candidates): each single intervention of a VSL + RM analysis,
 * and the delay-optimal plan of an emission analysis, since each is also a plan of the analysis's problem,
 * then the no-control plan (a plan of every problem). A planner reads VSL alone, RM alone and both side by
 * side; null when only the analysis's own MPC ran and it beat no control.
 */
export function candidatesPanel(summary) {
  const list = summary && Array.isArray(summary.candidates) ? summary.candidates : [];
  const isNoControl = (c) => c.label === 'no-control';
  if (list.filter((c) => !isNoControl(c)).length < 2 && !(summary && summary.no_control_won)) return null;
  const optimised = summary.measure || 'tts';
  const label = measureLabel;
  const extra = optimised !== 'tts' ? [optimised] : [];
  return h('section.panel', { 'aria-labelledby': 'cand-h', dataset: { panel: 'candidates' } },
    h('h2#cand-h', 'Which controls, which objective'),
    h('p.hint', 'Each row is one MPC run of this analysis, its plan re-simulated on the exact model. A plan of one intervention is a plan of both, and a delay-optimal plan is a plan for any measure, so the result reports the best row by ',
      label(optimised), '. The last row is no control (nothing posted): where it is reported, every MPC’s plan did worse.'),
    h('div.table-wrap', h('table.compact', { dataset: { testid: 'candidates' } },
      h('caption', 'MPC runs of this analysis, and no control'),
      h('thead', h('tr', h('th', { scope: 'col' }, 'controls'), h('th', { scope: 'col' }, 'minimised'),
        h('th.num', { scope: 'col' }, 'controllable congestion'),
        ...extra.map((k) => h('th.num', { scope: 'col' }, `controllable ${label(k)}`)),
        h('th.num', { scope: 'col' }, 'failed windows'), h('th.num', { scope: 'col' }, 'time (s)'))),
      h('tbody', list.map((c) => h('tr', { dataset: { candidate: c.label || '' }, class: c.chosen ? 'optimised' : '' },
        h('th', { scope: 'row' }, isNoControl(c) ? 'no control' : interventionsText(c.interventions), c.chosen ? h('span.badge.optimised', 'reported') : ''),
        h('td', isNoControl(c) ? '–' : label(c.measure)),
        h('td.num', pct((c.controllable || {}).tts)),
        ...extra.map((k) => h('td.num', pct((c.controllable || {})[k]))),
        h('td.num', String(c.windows_failed ?? '–')), h('td.num', num(c.wall_s, 0))))))));
}

/** does the result have queued ramps (ramp fields and figures)? */
export function hasRamps(summary) {
  return Boolean(summary && ((Array.isArray(summary.ramps) && summary.ramps.length) || (summary.interventions || []).some((k) => (controlOf(k) || {}).axis === 'ramps')));
}

/** The ramp section: queue series with their limit (figure ramp-queues) and a table of the ramps. */
export function rampPanel(summary) {
  if (!hasRamps(summary)) return null;
  const ramps = summary.ramps || [];
  return h('section.panel', { 'aria-labelledby': 'ramp-h', dataset: { panel: 'ramps' } },
    h('h2#ramp-h', 'On-ramp queues and metering rates'),
    h('p.hint', 'Queue at each queued on-ramp without control (dotted) and with control (solid), its longest allowed queue as a red dashed line; below, the metering rate with the ramp capacity (= no metering) dotted.'),
    ramps.length ? h('div.table-wrap', h('table.compact', { dataset: { testid: 'ramps' } },
      h('caption', 'Queued on-ramps'),
      h('thead', h('tr', h('th', { scope: 'col' }, 'ramp'), h('th.num', { scope: 'col' }, 'segment'), h('th.num', { scope: 'col' }, 'capacity (veh/h)'),
        h('th', { scope: 'col' }, 'metered'), h('th.num', { scope: 'col' }, 'longest queue (veh)'))),
      h('tbody', ramps.map((r, j) => h('tr', h('th', { scope: 'row' }, `ramp ${j + 1}`), h('td.num', String(r.segment)), h('td.num', num(r.capacity_veh_h, 0)),
        h('td', r.metered ? 'yes' : 'no'), h('td.num', typeof r.max_queue_veh === 'number' ? num(r.max_queue_veh, 0) : 'no limit')))))) : null,
    h('div.figure.tall', { dataset: { figure: 'ramp-queues' } }));
}

/** figure labels (for screen readers) of the panels above, from GET /meta */
export const figureLabel = figureTitle;
