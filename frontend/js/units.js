// Metric inside, US customary at the edge: every number the dashboard shows passes through here.

export const MI_KM = 1.609344;
const KEY = 'ccong.units';
let current = (() => {
  try { return localStorage.getItem(KEY) === 'us' ? 'us' : 'metric'; } catch { return 'metric'; }
})();
const listeners = new Set();

export function units() { return current; }
export function isUS() { return current === 'us'; }
export function setUnits(u) {
  const next = u === 'us' ? 'us' : 'metric';
  if (next === current) return;
  current = next;
  try { localStorage.setItem(KEY, current); } catch { /* private mode */ }
  for (const f of listeners) f(current);
}
export function onUnits(f) { listeners.add(f); return () => listeners.delete(f); }

// ---- quantities: [to display, from display, unit label] ----
const Q = {
  speed: { us: [(v) => v / MI_KM, (v) => v * MI_KM, 'mph'], metric: [(v) => v, (v) => v, 'km/h'] },
  length: { us: [(v) => v / MI_KM, (v) => v * MI_KM, 'mi'], metric: [(v) => v, (v) => v, 'km'] },
  shortLength: { us: [(v) => v / 0.0003048, (v) => v * 0.0003048, 'ft'], metric: [(v) => v * 1000, (v) => v / 1000, 'm'] },
  density: { us: [(v) => v * MI_KM, (v) => v / MI_KM, 'veh/mi/lane'], metric: [(v) => v, (v) => v, 'veh/km/lane'] },
  densityAll: { us: [(v) => v * MI_KM, (v) => v / MI_KM, 'veh/mi'], metric: [(v) => v, (v) => v, 'veh/km'] },
  distanceTravelled: { us: [(v) => v / MI_KM, (v) => v * MI_KM, 'veh·mi'], metric: [(v) => v, (v) => v, 'veh·km'] },
  area: { us: [(v) => v / (MI_KM * MI_KM), (v) => v * MI_KM * MI_KM, 'mi²/h'], metric: [(v) => v, (v) => v, 'km²/h'] },
};

export function conv(kind, v) {
  if (v === null || v === undefined || !Number.isFinite(Number(v))) return v;
  return Q[kind][current][0](Number(v));
}
export function unconv(kind, v) {
  if (v === null || v === undefined || v === '' || !Number.isFinite(Number(v))) return v;
  return Q[kind][current][1](Number(v));
}
export function unit(kind) { return Q[kind][current][2]; }

export function fmt(v, digits = 1) {
  if (v === null || v === undefined || v === '') return '–';
  const n = Number(v);
  if (!Number.isFinite(n)) return String(v);
  if (Math.abs(n) < 0.5 * 10 ** -digits) return (0).toFixed(digits); // no '-0.0'
  return n.toLocaleString('en-US', { minimumFractionDigits: digits, maximumFractionDigits: digits });
}
/** a number in the current units, with its unit */
export function show(kind, v, digits = 1) {
  if (v === null || v === undefined) return '–';
  return `${fmt(conv(kind, v), digits)} ${unit(kind)}`;
}
export const speed = (v, d = 0) => show('speed', v, d);
export const length = (v, d = 2) => show('length', v, d);
export function pct(v, digits = 1) {
  if (v === null || v === undefined || !Number.isFinite(Number(v))) return '–';
  return `${fmt(Number(v) * 100, digits)} %`;
}

/**
 * How to show a metric summary key (`..._kmh`, `..._km`, `..._veh_h`, ...) in the current units:
 * {label, unit, value}. Keys the dashboard does not know are shown as they come.
 */
export function describeKey(key, value) {
  const label0 = key.replace(/_/g, ' ');
  const n = Number(value);
  const numeric = typeof value === 'number' || (typeof value === 'string' && value !== '' && Number.isFinite(n));
  if (!numeric) return { label: label0, unit: '', value, numeric: false };
  const tail = (suffix, kind, name) => {
    const base = key.slice(0, -suffix.length).replace(/_/g, ' ');
    return { label: name || base, unit: unit(kind), value: conv(kind, n), numeric: true };
  };
  if (/^(vkt|vmt)_veh_(km|mi)$/.test(key)) return { label: 'vehicle distance travelled', unit: unit('distanceTravelled'), value: conv('distanceTravelled', key.endsWith('_mi') ? n * MI_KM : n), numeric: true };
  if (key.endsWith('_mi') || key.endsWith('_mph')) return null; // the dashboard converts the metric twin itself
  if (key.endsWith('_kmh')) return tail('_kmh', 'speed');
  if (key.endsWith('_veh_km_lane')) return tail('_veh_km_lane', 'density');
  if (key.endsWith('_veh_km')) return tail('_veh_km', 'densityAll');
  if (key.endsWith('_km2_h')) return tail('_km2_h', 'area');
  if (key.endsWith('_km')) return tail('_km', 'length');
  const plain = [
    ['_veh_h_lane', 'veh/h/lane'], ['_person_h', 'person·h'], ['_min', 'min'], ['_s', 's'], ['_veh', 'veh'],
  ];
  if (key.endsWith('_veh_h')) {
    const flow = !/(tts|vht|delay|time)/.test(key) && /(demand|flow|capacity|inflow|outflow)/.test(key);
    return { label: key.slice(0, -6).replace(/_/g, ' '), unit: flow ? 'veh/h' : 'veh·h', value: n, numeric: true };
  }
  for (const [suf, u] of plain) {
    if (key.endsWith(suf)) return { label: key.slice(0, -suf.length).replace(/_/g, ' '), unit: u, value: n, numeric: true };
  }
  if (/(congestion|ratio|share|fraction|error)$/.test(key)) return { label: label0, unit: '%', value: n * 100, numeric: true };
  return { label: label0, unit: '', value: n, numeric: true };
}
