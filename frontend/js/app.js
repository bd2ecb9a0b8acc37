// The dashboard's entry point: the route table, the API-key form, the units toggle and the health line.
// Routing itself lives in router.js; pages navigate with ctx.go (or router.js's go), never through here.

import { h, announce } from './dom.js';
import { ApiError, apiKey, setApiKey } from './api.js';
import { units, setUnits, onUnits } from './units.js';
import { startRouter } from './router.js';
import * as corridors from './pages/corridors.js';
import * as newAnalysis from './pages/new-analysis.js';
import * as analysis from './pages/analysis.js';
import * as portfolio from './pages/portfolio.js';
import * as sweeps from './pages/sweeps.js';
import * as plan from './pages/plan.js';
import * as studies from './pages/studies.js';

const ROUTES = [
  [/^\/?$/, corridors.list, 'corridors'],
  [/^\/corridors\/?$/, corridors.list, 'corridors'],
  [/^\/corridors\/([\w-]+)$/, corridors.detail, 'corridors'],
  [/^\/new\/?$/, newAnalysis.render, 'new'],
  [/^\/analyses\/?$/, analysis.list, 'analyses'],
  [/^\/analyses\/([\w-]+)$/, analysis.detail, 'analyses'],
  [/^\/portfolio\/?$/, portfolio.render, 'portfolio'],
  [/^\/sweeps\/?$/, sweeps.list, 'sweeps'],
  [/^\/sweeps\/([\w-]+)$/, sweeps.detail, 'sweeps'],
  [/^\/studies\/?$/, studies.list, 'studies'],
  [/^\/studies\/([\w-]+)$/, studies.detail, 'studies'],
  [/^\/scenarios\/([\w-]+)\/plan$/, plan.render, 'corridors'],
];

function notFound(root, path) {
  root.append(h('h1', 'Page not found'), h('p', 'No page at ', h('code', path), '. ', h('a', { href: '#/corridors' }, 'Go to corridors')));
}

function pageError(root, e, retry) {
  if (e instanceof ApiError && e.status === 401) {
    root.append(keyForm(e.message, retry));
    return false;
  }
  console.error(e);
  root.append(h('div.msg.error', { role: 'alert' },
    e instanceof ApiError ? e.message : `Something went wrong: ${e.message}`));
  return true;
}

/** The service requires API keys: ask for one (sent as Authorization: Bearer KEY). */
function keyForm(message, retry) {
  const input = h('input#api-key', { type: 'password', name: 'key', autocomplete: 'off', required: true });
  const form = h('form.panel', { onsubmit: (ev) => { ev.preventDefault(); setApiKey(input.value.trim()); retry(); } },
    h('h1', 'API key needed'),
    h('div.msg.warn', { role: 'alert' }, message, apiKey() ? ' The key given was refused.' : ''),
    h('div.field', h('label', { for: 'api-key' }, 'Your agency\'s API key'), input,
      h('div.hint', 'Created with `ccong agency create NAME`; kept in this browser tab only.')),
    h('button', { type: 'submit' }, 'Use this key'));
  return form;
}

function initUnits(currentRouter) {
  const radios = document.querySelectorAll('input[name="units"]');
  for (const r of radios) {
    r.checked = r.value === units();
    r.addEventListener('change', () => { if (r.checked) setUnits(r.value); });
  }
  document.documentElement.dataset.units = units();
  onUnits((u) => {
    for (const r of radios) r.checked = r.value === u;
    document.documentElement.dataset.units = u;
    announce(u === 'us' ? 'Units: US customary (miles, mph)' : 'Units: metric (kilometres, km/h)');
    const router = currentRouter();
    const page = router.activePage();
    if (page && typeof page.onUnits === 'function') page.onUnits(u);
    else router.route({ keepFocus: true });
  });
}

async function initHealth() {
  const el = document.getElementById('health');
  try {
    const r = await fetch('/healthz');
    const body = await r.json();
    const broker = body.broker || {};
    el.textContent = `${body.mode || ''} service · database ${body.database && body.database.dialect} · ` +
      `jobs: ${broker.kind || 'broker'}${broker.workers ? ` (${broker.workers} worker${broker.workers > 1 ? 's' : ''})` : ''} · ${body.status}`;
  } catch {
    el.textContent = 'service health unknown';
  }
}

let router = null;
initUnits(() => router);
initHealth();
router = startRouter({ root: document.getElementById('main'), routes: ROUTES, notFound, onError: pageError });
