// Compare: two sessions side by side at one place (A/B), their map points overlaid, their
// images, and the relative pose between them (as RTAB-Map's database viewer compares nodes).
import { get, query } from './api.js';
import { MapView } from './map.js';
import { thumbnailFigure } from './place.js';
import { add, definitionList, errorBox, fmtDate, fmtNumber, h, isPlaced, stateBadge } from './ui.js';

export const name = 'compare';

const COLOR_A = [255, 159, 67], COLOR_B = [72, 180, 255];

// ---- rigid transforms {t: [x, y, z], q: [x, y, z, w]} (Hamilton, xyzw as the API)

export function poseOf(p) {
  p = p || {};
  return { t: [p.x || 0, p.y || 0, p.z || 0], q: [p.qx || 0, p.qy || 0, p.qz || 0, p.qw === undefined ? 1 : p.qw] };
}

function qmul(a, b) {
  return [
    a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1],
    a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0],
    a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3],
    a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2],
  ];
}

function rotate(q, v) {
  const r = qmul(qmul(q, [v[0], v[1], v[2], 0]), [-q[0], -q[1], -q[2], q[3]]);
  return [r[0], r[1], r[2]];
}

export function inverse(T) {
  const qi = [-T.q[0], -T.q[1], -T.q[2], T.q[3]];
  const t = rotate(qi, T.t);
  return { t: [-t[0], -t[1], -t[2]], q: qi };
}

export function compose(A, B) {
  const t = rotate(A.q, B.t);
  return { t: [A.t[0] + t[0], A.t[1] + t[1], A.t[2] + t[2]], q: qmul(A.q, B.q) };
}

export function angleDeg(T) {
  const w = Math.min(1, Math.abs(T.q[3]) / Math.hypot(...T.q));
  return (2 * Math.acos(w) * 180) / Math.PI;
}

function describePose(T) {
  const d = Math.hypot(...T.t);
  return `${fmtNumber(d, 3)} m (x ${fmtNumber(T.t[0], 3)}, y ${fmtNumber(T.t[1], 3)}, z ${fmtNumber(T.t[2], 3)}), rotation ${fmtNumber(angleDeg(T), 2)}°`;
}

/// The sample of a relative trajectory nearest in time.
function nearestSample(samples, stampNs) {
  let best = null, bestD = Infinity;
  for (const s of samples) {
    const d = Math.abs(Number(s.stampNs) - stampNs);
    if (d < bestD) { bestD = d; best = s; }
  }
  return best;
}

/// The point of B's trajectory closest to A's (a place both saw), or null.
function closestApproach(ta, tb) {
  let best = null, bestD = Infinity;
  const step = Math.max(1, Math.floor(tb.length / 400));
  for (let j = 0; j < tb.length; j += step) {
    const pb = tb[j].pose || {};
    for (let i = 0; i < ta.length; i += Math.max(1, Math.floor(ta.length / 400))) {
      const pa = ta[i].pose || {};
      const d = ((pa.x || 0) - (pb.x || 0)) ** 2 + ((pa.y || 0) - (pb.y || 0)) ** 2 + ((pa.z || 0) - (pb.z || 0)) ** 2;
      if (d < bestD) { bestD = d; best = { x: pb.x || 0, y: pb.y || 0, z: pb.z || 0 }; }
    }
  }
  return best;
}

export async function render(main, where, { signal }) {
  const ida = where.query.get('a'), idb = where.query.get('b');
  document.title = 'Compare · vlma';
  if (!ida || !idb) {
    main.append(h('h1', null, 'Compare two sessions'), h('p', null, 'Pick two sessions from a place on an asset\'s map (tick "compare" on two observations).'));
    return;
  }
  const [a, b] = await Promise.all([get(`/v1/sessions/${encodeURIComponent(ida)}`, { signal }), get(`/v1/sessions/${encodeURIComponent(idb)}`, { signal })]);
  main.append(h('nav', { class: 'crumbs', 'aria-label': 'Breadcrumb' }, h('a', { href: '#/' }, 'Assets'), ' / ',
    h('a', { href: `#/assets/${encodeURIComponent(a.asset)}` }, a.asset), ' / compare'),
  h('h1', null, `Compare ${a.name} and ${b.name}`));
  if (a.asset !== b.asset) {
    main.append(errorBox('These two sessions belong to different assets, so they share no frame to compare in.'));
    return;
  }
  if (!isPlaced(a.state) || !isPlaced(b.state)) {
    main.append(errorBox('Both sessions must be placed in the asset frame (root or aligned) to be compared at a place.'));
    return;
  }
  const [ta, tb, alb, ala] = await Promise.all([
    get(`/v1/sessions/${a.sessionId}/trajectory${query({ frame: 'asset' })}`, { signal }),
    get(`/v1/sessions/${b.sessionId}/trajectory${query({ frame: 'asset' })}`, { signal }),
    b.state === 'SESSION_STATE_ALIGNED' ? get(`/v1/sessions/${b.sessionId}/alignment`, { signal }) : null,
    a.state === 'SESSION_STATE_ALIGNED' ? get(`/v1/sessions/${a.sessionId}/alignment`, { signal }) : null,
  ]);
  let place = ['x', 'y', 'z'].every((k) => where.query.has(k)) ? { x: Number(where.query.get('x')), y: Number(where.query.get('y')), z: Number(where.query.get('z')) } : null;
  const chosen = !!place;
  if (!place) place = closestApproach(ta.samples || [], tb.samples || []);
  if (!place) {
    main.append(errorBox('These sessions have no trajectory samples to compare.'));
    return;
  }
  const obs = await get(`/v1/assets/${encodeURIComponent(a.asset)}/observations${query({ x: place.x, y: place.y, z: place.z, radiusM: 10 })}`, { signal });
  const oa = (obs.observations || []).find((o) => String(o.sessionId) === String(a.sessionId));
  const ob = (obs.observations || []).find((o) => String(o.sessionId) === String(b.sessionId));

  const column = (s, o, color, label) => h('section', { class: 'panel compare-col', dataset: { session: s.sessionId } },
    h('h2', null, h('span', { class: 'swatch', style: { background: `rgb(${color.join(',')})` }, 'aria-hidden': 'true' }), `${label}: `,
      h('a', { href: `#/sessions/${s.sessionId}` }, s.name)),
    h('p', null, fmtDate(s.captureTime), ' ', stateBadge(s.state)),
    o ? thumbnailFigure(s, o.stampNs, `${fmtNumber(o.distanceM, 1)} m from the place${o.inCameraView ? ', in the picture' : ''}`)
      : h('p', { class: 'muted' }, 'No keyframe of this session within 10 m of the place.'));

  const map = new MapView({ asset: a.asset, id: 'compare-map', label: `Map points of ${a.name} (orange) and ${b.name} (blue) around the place` });
  signal.addEventListener('abort', () => map.destroy());
  map.setColorMode('session');
  add(main,
    h('p', { class: 'muted' }, chosen ? `At x ${fmtNumber(place.x, 2)}, y ${fmtNumber(place.y, 2)}, z ${fmtNumber(place.z, 2)} m (asset frame).`
      : `No place was chosen: shown where the two trajectories come closest (x ${fmtNumber(place.x, 2)}, y ${fmtNumber(place.y, 2)} m).`),
    h('div', { class: 'compare' }, column(a, oa, COLOR_A, 'A'), column(b, ob, COLOR_B, 'B')),
    h('section', { class: 'panel', 'aria-labelledby': 'rel-title', id: 'relative-pose' }, h('h2', { id: 'rel-title' }, 'Relative pose of B with respect to A'),
      relativeFacts(a, b, oa, ob, alb, ala)),
    h('section', { class: 'panel', 'aria-labelledby': 'overlay-title' }, h('h2', { id: 'overlay-title' }, 'Maps overlaid'),
      h('p', { class: 'muted small' }, 'Points of A in orange, B in blue: where they coincide the alignment is good.'), map.element));
  await map.load().catch((e) => main.append(errorBox(`The map could not be loaded: ${e.message}`)));
  const xyz = (t) => new Float64Array((t.samples || []).flatMap((x) => [x.pose.x || 0, x.pose.y || 0, x.pose.z || 0]));
  map.setSessions([
    { id: String(a.sessionId), name: a.name, color: COLOR_A, visible: true, xyz: xyz(ta) },
    { id: String(b.sessionId), name: b.name, color: COLOR_B, visible: true, xyz: xyz(tb) },
  ]);
  map.setPlace({ ...place, radius: 1 });
  map.focus(place.x, place.y, 40);
}

function relativeFacts(a, b, oa, ob, alb, ala) {
  const rows = [];
  if (oa && ob) {
    const T = compose(inverse(poseOf(oa.tAssetCamera)), poseOf(ob.tAssetCamera));
    rows.push(['Camera B in camera A (at this place)', describePose(T), 'camera']);
  }
  const measured = (al, ref, target, obsTarget, invert) => {
    const rel = al && (al.relative || []).find((r) => String(r.referenceSessionId) === String(ref.sessionId));
    if (!rel || !(rel.samples || []).length) return null;
    const stamp = obsTarget ? Number(obsTarget.stampNs) : Number(rel.samples[Math.floor(rel.samples.length / 2)].stampNs);
    const s = nearestSample(rel.samples, stamp);
    const T = poseOf(s.pose);  // T_ref_target: maps the target's world into the reference's
    return [`${b.name}'s world in ${a.name}'s world (measured when ${target.name} was aligned)`, describePose(invert ? inverse(T) : T), 'measured'];
  };
  rows.push(measured(alb, a, b, ob, false) || measured(ala, b, a, oa, true) ||
    ['Measured directly', 'Neither session was aligned against the other: they are related through the asset frame only.']);
  return definitionList(rows);
}
