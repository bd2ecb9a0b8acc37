// A screened result (options.fidelity "screen", issue 30): a faster estimate of controllable congestion whose
// plan is re-simulated on the exact model, so achievable, within its stated error of the full MPC's. Wherever its CC
// is shown it carries the badge "screen ± N points" (N: its stated error, screen_error_points), in text, with
// where N comes from (screen_error_basis) as its title.

import { h } from '../dom.js';
import { meta } from '../meta.js';

/** whether a result summary (or a study's day row) is a screening estimate */
export const isScreen = (s) => Boolean(s && s.fidelity === 'screen');

/** where the stated error comes from: the result's own basis, else the service's (GET /meta) */
export function screenBasis(s) {
  const offered = (meta().fidelities || []).find((f) => f.key === 'screen');
  return (s && s.screen_error_basis) || (offered && offered.error_basis) || 'a screening estimate, not the full MPC';
}

/** the badge's text: "screen ± 0.36 points" */
export function screenText(s) {
  const err = s.screen_error_points;
  return err === null || err === undefined ? 'screen' : `screen ± ${err} points`;
}

/** the badge beside a screened CC (null for a full MPC's); describedBy: the id of a longer description */
export function screenBadge(s, describedBy = null) {
  if (!isScreen(s)) return null;
  return h('span.badge.screen', { title: screenBasis(s), 'aria-describedby': describedBy, dataset: { testid: 'screen-badge' } }, screenText(s));
}

/** the result page's note under the headline: what a screen is and its stated error's basis */
export function screenNote(s, id) {
  if (!isScreen(s)) return null;
  return h('div.msg.info', { id, role: 'note', dataset: { testid: 'screen-note' } },
    h('strong', `Screening estimate (${screenText(s)}). `),
    'A faster run of the MPC (longer horizons, fewer windows) whose plan is re-simulated on the exact model: the controllable congestion is achievable, and the full MPC\'s is within the stated error of it on the cases measured. ',
    `Stated error: ${screenBasis(s)}. Run the analysis again with Fidelity "Full MPC" for the reference figure.`);
}
