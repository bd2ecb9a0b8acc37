// The dashboard: hash routes in one page. Each page is `render(root, ctx)`; ctx.signal aborts its
// requests and timers when the route changes, ctx.every() polls.

import { h, clear, announce } from './dom.js';
import { ApiError, apiKey, setApiKey } from './api.js';
import { units, setUnits, onUnits } from './units.js';
import { purgeAll } from './plots.js';
import * as corridors from './pages/corridors.js';
import * as newAnalysis from './pages/new-analysis.js';
import * as analysis from './pages/analysis.js';
import * as portfolio from './pages/portfolio.js';
import * as sweeps from './pages/sweeps.js';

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
];

const main = document.getElementById('main');
let active = null; // {controller, page}

function parseHash() {
  const raw = decodeURIComponent(window.location.hash.replace(/^#/, '')) || '/';
  const [path, qs] = raw.split('?');
  return { path, query: Object.fromEntries(new URLSearchParams(qs || '')) };
}

export function go(hash) {
  if (window.location.hash === hash) route();
  else window.location.hash = hash;
}

async function route({ keepFocus = false } = {}) {
  if (active) {
    active.controller.abort();
    for (const f of active.cleanups) { try { f(); } catch { /* ignore */ } }
  }
  purgeAll(main);
  const { path, query } = parseHash();
  const found = ROUTES.map(([re, fn, nav]) => [re.exec(path), fn, nav]).find(([m]) => m);
  const controller = new AbortController();
  const cleanups = [];
  active = { controller, cleanups, page: null };
  const ctx = {
    params: found ? found[0].slice(1) : [],
    query,
    signal: controller.signal,
    onCleanup: (f) => cleanups.push(f),
    every(ms, f) {
      let stopped = false;
      let timer = null;
      const tick = async () => {
        if (stopped || controller.signal.aborted) return;
        let again = true;
        try { again = (await f()) !== false; } catch (e) { if (e.name !== 'AbortError') console.error(e); }
        if (again && !stopped && !controller.signal.aborted) timer = setTimeout(tick, ms);
      };
      timer = setTimeout(tick, ms);
      cleanups.push(() => { stopped = true; clearTimeout(timer); });
    },
    setTitle(t) { document.title = `${t} · ccong`; },
    rerender: () => route({ keepFocus: true }),
  };
  for (const a of document.querySelectorAll('[data-nav]')) {
    if (found && a.dataset.nav === found[2]) a.setAttribute('aria-current', 'page');
    else a.removeAttribute('aria-current');
  }
  clear(main);
  if (!found) {
    main.append(h('h1', 'Page not found'), h('p', 'No page at ', h('code', path), '. ', h('a', { href: '#/corridors' }, 'Go to corridors')));
    return;
  }
  try {
    active.page = (await found[1](main, ctx)) || null;
  } catch (e) {
    if (e.name === 'AbortError') return;
    if (e instanceof ApiError && e.status === 401) {
      main.append(keyForm(e.message));
      return;
    }
    console.error(e);
    main.append(h('div.msg.error', { role: 'alert' },
      e instanceof ApiError ? e.message : `Something went wrong: ${e.message}`));
  }
  if (!keepFocus) {
    const h1 = main.querySelector('h1');
    if (h1) { h1.setAttribute('tabindex', '-1'); h1.focus({ preventScroll: true }); }
  }
}

/** The service requires API keys: ask for one (sent as Authorization: Bearer KEY). */
function keyForm(message) {
  const input = h('input#api-key', { type: 'password', name: 'key', autocomplete: 'off', required: true });
  const form = h('form.panel', { onsubmit: (ev) => { ev.preventDefault(); setApiKey(input.value.trim()); route(); } },
    h('h1', 'API key needed'),
    h('div.msg.warn', { role: 'alert' }, message, apiKey() ? ' The key given was refused.' : ''),
    h('div.field', h('label', { for: 'api-key' }, 'Your agency\'s API key'), input,
      h('div.hint', 'Created with `ccong agency create NAME`; kept in this browser tab only.')),
    h('button', { type: 'submit' }, 'Use this key'));
  return form;
}

function initUnits() {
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
    if (active && active.page && typeof active.page.onUnits === 'function') active.page.onUnits(u);
    else route({ keepFocus: true });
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

initUnits();
initHealth();
window.addEventListener('hashchange', () => route());
route({ keepFocus: true });
