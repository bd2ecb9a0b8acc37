// The REST API (/api/v1). Errors come back as {message, errors: [{field, message}]}.

import { units } from './units.js';

export const API = '/api/v1';

export class ApiError extends Error {
  constructor(status, message, errors = []) {
    super(message);
    this.status = status;
    this.errors = errors;
  }
}

async function request(method, path, { json, form, signal, query } = {}) {
  const url = new URL(path.startsWith('/') ? path : `${API}/${path}`, window.location.origin);
  for (const [k, v] of Object.entries(query || {})) if (v !== undefined && v !== null) url.searchParams.set(k, v);
  const init = { method, signal, headers: { Accept: 'application/json' } };
  const key = apiKey();
  if (key) init.headers.Authorization = `Bearer ${key}`;
  if (json !== undefined) {
    init.headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(json);
  } else if (form) {
    init.body = form;
  }
  let resp;
  try {
    resp = await fetch(url, init);
  } catch (e) {
    if (e.name === 'AbortError') throw e;
    throw new ApiError(0, `The service at ${window.location.origin} did not answer (${e.message}). Is ccong serve running?`);
  }
  const text = await resp.text();
  let body = null;
  try { body = text ? JSON.parse(text) : null; } catch { body = null; }
  if (!resp.ok) {
    const message = (body && (body.message || (typeof body.detail === 'string' && body.detail))) || `${resp.status} ${resp.statusText}`;
    throw new ApiError(resp.status, message, (body && Array.isArray(body.errors)) ? body.errors : []);
  }
  return body;
}

// ---- API keys (a service started with --require-keys): kept for this browser tab only ----
const KEY = 'ccong.apiKey';
export function apiKey() {
  try { return sessionStorage.getItem(KEY) || ''; } catch { return ''; }
}
export function setApiKey(k) {
  try { if (k) sessionStorage.setItem(KEY, k); else sessionStorage.removeItem(KEY); } catch { /* private mode */ }
}

export const get = (path, opts) => request('GET', path, opts);
export const post = (path, json, opts = {}) => request('POST', path, { ...opts, json });
export const upload = (path, form, opts = {}) => request('POST', path, { ...opts, form });

/** A figure of the API in the current units. */
export const figure = (path, opts = {}) => get(path, { ...opts, query: { units: units() } });

export const TERMINAL = new Set(['succeeded', 'failed', 'cancelled']);
