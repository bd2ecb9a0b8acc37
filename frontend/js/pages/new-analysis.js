// New analysis: a stored scenario or the built-in synthetic bottleneck, options with their defaults
// and units, submit (202) and go to the analysis page (progress, then the result).

import { h, clear, announce } from '../dom.js';
import { get, post } from '../api.js';
import { fmt } from '../units.js';
import { items, markFields, errorBox } from '../components/errors.js';
import { field, metricText, refreshUnits, valueOf, optionsFieldset, readOptions } from '../components/options-form.js';
import { fitReportPanel } from '../components/fit-report.js';
import { interventionsFieldset, readInterventions, hasMeterableRamp } from '../components/interventions.js';
import { loadMeta } from '../meta.js';

export async function render(root, ctx) {
  ctx.setTitle('New analysis');
  root.append(h('h1', 'New analysis'));
  const [{ items: corridors }] = await Promise.all([get('corridors', { signal: ctx.signal, query: { limit: 1000 } }), loadMeta()]);
  const wantCorridor = ctx.query.corridor || '';
  const wantScenario = ctx.query.scenario || '';
  const useStored = Boolean(wantCorridor || wantScenario) && corridors.length > 0;

  const form = h('form', { novalidate: true, 'aria-describedby': 'new-hint' });
  const srcBuiltin = h('input', { type: 'radio', name: 'source', value: 'builtin', id: 'src-builtin', checked: !useStored });
  const srcStored = h('input', { type: 'radio', name: 'source', value: 'stored', id: 'src-stored', checked: useStored, disabled: corridors.length === 0 });

  // the built-ins: the paper's bottleneck, and the merge with a queued (meterable) on-ramp (issue 13)
  const BUILTINS = {
    'synthetic-bottleneck': { peak: 5500, peakHint: 'upstream demand during the 30-minute peak (4000 veh/h outside it)', meterable: false },
    'synthetic-merge': { peak: 1200, peakHint: 'on-ramp demand during the 30-minute peak (400 veh/h outside it; mainline 4400 veh/h in the peak, 3600 outside)', meterable: true },
  };
  const builtinSel = h('select', { id: 'builtin-sel', name: 'builtin' },
    h('option', { value: 'synthetic-bottleneck' }, 'Synthetic bottleneck'),
    h('option', { value: 'synthetic-merge', selected: ctx.query.builtin === 'synthetic-merge' }, 'Synthetic merge (on-ramp)'));
  const builtinBox = h('div.fields',
    h('div.field', h('label', { for: 'builtin-sel' }, 'Built-in scenario'), builtinSel),
    field({ name: 'peak_demand_veh_h', label: 'Peak demand', unitText: 'veh/h', value: 5500, min: 0, max: 20000, step: 50, hint: 'upstream demand during the 30-minute peak (4000 veh/h outside it)' }),
    field({ name: 'steps', label: 'Period', unitText: 'steps of 10 s', placeholder: '720', min: 1, max: 720, step: 1, hint: 'default 720 steps = 2 h; fewer steps give a quick look' }));
  const builtinInfo = h('p.hint', 'Case Study I of the paper: 25 segments of ', metricText('length', 0.4, 2), ', 4 lanes dropping to 2 for the last 5; speed limits on the last 15 segments; free-flow speed ', metricText('speed', 120, 0), '.',
    h('span', { dataset: { builtin: 'synthetic-merge' } }, ' The synthetic merge adds an on-ramp at segment 18 (capacity 1800 veh/h, so it queues and can be metered).'));
  const interventions = interventionsFieldset();
  let storedMeterable = false;
  function syncBuiltin() {
    const b = BUILTINS[builtinSel.value];
    const peak = form.elements.namedItem('peak_demand_veh_h');
    if (peak && (peak.value === '' || Object.values(BUILTINS).some((x) => String(x.peak) === peak.value))) peak.value = String(b.peak);
    const hint = peak && peak.closest('.field').querySelector('.hint');
    if (hint) hint.textContent = b.peakHint;
    interventions.setRampMeterable(srcBuiltin.checked ? b.meterable : storedMeterable);
  }
  builtinSel.addEventListener('change', syncBuiltin);

  const corridorSel = h('select', { id: 'corridor-sel', name: 'corridor_id' },
    corridors.length ? corridors.map((c) => h('option', { value: c.id, selected: c.id === wantCorridor }, `${c.name} (${c.n_segments} segments)`)) : h('option', { value: '' }, 'no corridors stored'));
  const scenarioSel = h('select', { id: 'scenario-sel', name: 'scenario_id' });
  const scenarioNote = h('div.hint', { id: 'scenario-note' });
  async function loadScenarios() {
    clear(scenarioSel);
    clear(scenarioNote);
    if (!corridorSel.value) return;
    const { items: list } = await get(`corridors/${corridorSel.value}/scenarios`, { signal: ctx.signal, query: { limit: 1000 } });
    if (!list.length) {
      scenarioSel.append(h('option', { value: '' }, 'no scenarios on this corridor'));
      scenarioNote.append('Add a scenario (its demand series) on the ', h('a', { href: `#/corridors/${corridorSel.value}` }, 'corridor page'), '.');
      return;
    }
    for (const s of list) scenarioSel.append(h('option', { value: s.id, selected: s.id === wantScenario }, `${s.name} · ${s.steps} steps of ${fmt(s.step_s, 0)} s`));
  }
  corridorSel.addEventListener('change', async () => { await loadScenarios(); await showFit(); });
  const fitBox = h('div', { id: 'scenario-fit', style: { gridColumn: '1 / -1' } });
  async function showFit() {  // an observed scenario: its model fit, before any analysis is run
    clear(fitBox);
    storedMeterable = false;
    if (!scenarioSel.value) { syncBuiltin(); return; }
    const sc = await get(`scenarios/${scenarioSel.value}`, { signal: ctx.signal });
    const panel = fitReportPanel(sc.observed && sc.observed.fit_report);
    if (panel) fitBox.append(panel);
    storedMeterable = hasMeterableRamp(sc.scenario);
    syncBuiltin();
  }
  scenarioSel.addEventListener('change', showFit);
  const storedBox = h('div.fields',
    h('div.field', h('label', { for: 'corridor-sel' }, 'Corridor'), corridorSel),
    h('div.field', h('label', { for: 'scenario-sel' }, 'Scenario'), scenarioSel, scenarioNote), fitBox);

  function syncSource() {
    const builtin = srcBuiltin.checked;
    builtinBox.hidden = !builtin;
    builtinInfo.hidden = !builtin;
    storedBox.hidden = builtin;
    for (const el of builtinBox.querySelectorAll('input')) el.disabled = !builtin;
    for (const el of builtinBox.querySelectorAll('select')) el.disabled = !builtin;
    for (const el of storedBox.querySelectorAll('select')) el.disabled = builtin;
    syncBuiltin();
  }
  srcBuiltin.addEventListener('change', syncSource);
  srcStored.addEventListener('change', syncSource);

  const status = h('div', { 'aria-live': 'polite' });
  const submit = h('button', { type: 'submit' }, 'Start analysis');
  form.append(
    h('p#new-hint.hint', 'The analysis runs as a job: you can leave this page and come back to it from Analyses.'),
    h('fieldset', h('legend', 'What to analyse'),
      h('label.choice', { for: 'src-builtin' }, srcBuiltin, 'A built-in synthetic corridor'),
      h('label.choice', { for: 'src-stored' }, srcStored, 'A stored scenario', corridors.length ? '' : h('span.hint', ' (none stored yet)')),
      builtinInfo, builtinBox, storedBox),
    interventions.fieldset,
    ...optionsFieldset(),
    h('div.fields', field({ name: 'label', label: 'Label', type: 'text', placeholder: 'the scenario name', hint: 'shown in the portfolio' })),
    h('div.row', submit),
    status);

  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clear(status);
    markFields(form, []);
    const body = { options: { ...readOptions(form), ...readInterventions(form) } };
    if (srcBuiltin.checked) {
      body.builtin = builtinSel.value;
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
      ctx.go(`#/analyses/${a.id}`);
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
  if (corridors.length) { await loadScenarios(); await showFit(); }
  return { onUnits: () => refreshUnits(root) };
}
