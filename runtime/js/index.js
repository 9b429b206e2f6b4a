// psdbake live drivers: the weights of psdbake's corrective morph targets at any pose.
//
// Implements the `extras.psdbake` block of a psdbake bake (format versions 1 and 2, documented in
// docs/drivers-format.md and psdbake/bake/metadata.py) exactly as psdbake's Python
// reference `DriverEvaluator` does:
//
//   1. per control, the value: rotation q_rel = q_rest^-1 q_local (x, y, z, w, both
//      normalised); translation t_local - t_rest; scalar: morph weight - rest_value;
//   2. features x (1 x D) per the control's parameterization, times its scale;
//   3. distances r_k to every example (per-control geodesic for rotations, summed in
//      quadrature) and the kernel phi(r_k / sigma);
//   4. cardinal weights c = phi A + p(x / sigma) B, clamp, normalize, times the falloff
//      coverage f(r);
//   5. target weights w = c E + o (o = drivers.target_offset; version 1: 0).
//
// No dependencies. `createDriver(block)` reads the block once (the only place that knows
// the file format: `parseBlock`) into preallocated Float64Arrays; `driver.update()` then
// evaluates without allocating.

/** Block versions this runtime reads. */
export const SUPPORTED_VERSIONS = Object.freeze([1, 2]);

const KERNELS = {
  gaussian: 0,
  inverse_multiquadric: 1,
  inverse_quadratic: 2,
  wendland: 3,
  multiquadric: 4,
  linear: 5,
  thin_plate: 6,
  cubic: 7,
  quintic: 8,
};
const NORMALIZE = { none: 0, always: 1, above_one: 2, bounded: 3 };
const PARAMETERIZATION = { rotvec: 0, swing_twist: 1, swing: 2, twist: 3, quaternion: 4 };
const KIND = { rotation: 0, translation: 1, scalar: 2 };
const INPUT_SIZE = [4, 3, 1];
const BOUND_BAND = 0.05; // psdbake.psd.solve.BOUND_BAND
const SMALL = 1e-12; // psdbake.psd.quaternions._SMALL
const PI = Math.PI;

class BlockError extends Error {
  constructor(message) {
    super(`psdbake drivers: ${message}`);
    this.name = 'PsdbakeBlockError';
  }
}
export { BlockError };

// ------------------------------------------------------------------------ reading the block

function fail(message) {
  throw new BlockError(message);
}

function finiteNumber(v, what) {
  if (typeof v !== 'number' || !Number.isFinite(v)) fail(`${what} must be a finite number, got ${JSON.stringify(v)}`);
  return v;
}

function matrix(rows, n, m, what) {
  // A list of n rows of m finite numbers -> row-major Float64Array(n * m).
  if (!Array.isArray(rows) || rows.length !== n) fail(`${what} must have ${n} rows, got ${Array.isArray(rows) ? rows.length : typeof rows}`);
  const out = new Float64Array(n * m);
  for (let i = 0; i < n; i++) {
    const row = rows[i];
    if (!Array.isArray(row) || row.length !== m) fail(`${what}[${i}] must have ${m} entries`);
    for (let j = 0; j < m; j++) out[i * m + j] = finiteNumber(row[j], `${what}[${i}][${j}]`);
  }
  return out;
}

function vector(values, n, what) {
  if (!Array.isArray(values) || values.length !== n) fail(`${what} must have ${n} entries`);
  const out = new Float64Array(n);
  for (let i = 0; i < n; i++) out[i] = finiteNumber(values[i], `${what}[${i}]`);
  return out;
}

function choice(table, value, what) {
  if (!Object.prototype.hasOwnProperty.call(table, value)) fail(`unknown ${what} ${JSON.stringify(value)} (this runtime knows ${Object.keys(table).join(', ')})`);
  return table[value];
}

// psdbake.psd.pose_space._perpendicular_basis: (e1, e2, t) right-handed; for t = x, y, z
// the next axes (np.allclose: |t - axis| <= 1e-8 + 1e-5 |axis| per component).
function perpendicularBasis(t) {
  const axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
  for (let i = 0; i < 3; i++) {
    const a = axes[i];
    let close = true;
    for (let j = 0; j < 3; j++) if (!(Math.abs(t[j] - a[j]) <= 1e-8 + 1e-5 * Math.abs(a[j]))) close = false;
    if (close) return [axes[(i + 1) % 3], axes[(i + 2) % 3]];
  }
  const h = Math.abs(t[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
  let e1 = [h[1] * t[2] - h[2] * t[1], h[2] * t[0] - h[0] * t[2], h[0] * t[1] - h[1] * t[0]];
  const n = Math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]);
  e1 = [e1[0] / n, e1[1] / n, e1[2] / n];
  const e2 = [t[1] * e1[2] - t[2] * e1[1], t[2] * e1[0] - t[0] * e1[2], t[0] * e1[1] - t[1] * e1[0]];
  return [e1, e2];
}

function featureDims(kind, param, swingDims) {
  if (kind !== 0) return INPUT_SIZE[kind];
  return [3, swingDims + 1, swingDims, 1, 4][param];
}

function parseControl(c, i, column) {
  const where = `drivers.controls[${i}]`;
  if (c === null || typeof c !== 'object') fail(`${where} must be an object`);
  const kind = choice(KIND, c.kind, `${where}.kind`);
  const param = kind === 0 ? choice(PARAMETERIZATION, c.parameterization || 'rotvec', `${where}.parameterization`) : -1;
  const swingDims = c.swing_dims === undefined ? 2 : c.swing_dims;
  if (swingDims !== 2 && swingDims !== 3) fail(`${where}.swing_dims must be 2 or 3`);
  const scale = finiteNumber(c.scale, `${where}.scale`);
  if (!(scale > 0)) fail(`${where}.scale must be positive`);
  const dims = featureDims(kind, param, swingDims);
  const cols = c.columns;
  if (!Array.isArray(cols) || cols[0] !== column || cols[1] !== column + dims) {
    fail(`${where}.columns must be [${column}, ${column + dims}], got ${JSON.stringify(cols)}`);
  }
  let axis = [1, 0, 0];
  if (kind === 0 && c.twist_axis) {
    const t = Array.from(vector(c.twist_axis, 3, `${where}.twist_axis`));
    const n = Math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
    if (!(n > 1e-9)) fail(`${where}.twist_axis must not be zero`);
    axis = [t[0] / n, t[1] / n, t[2] / n];
  }
  const [e1, e2] = perpendicularBasis(axis);
  let rest;
  if (kind === 0) {
    rest = vector(c.rest_rotation, 4, `${where}.rest_rotation`);
    const n = Math.hypot(rest[0], rest[1], rest[2], rest[3]);
    if (!(n > 0)) fail(`${where}.rest_rotation must not be zero`);
  } else if (kind === 1) {
    rest = vector(c.rest_translation, 3, `${where}.rest_translation`);
  } else {
    rest = new Float64Array([finiteNumber(c.rest_value, `${where}.rest_value`)]);
    if (!Number.isInteger(c.target) || c.target < 0) fail(`${where}.target must be a morph target index`);
  }
  return {
    name: String(c.name),
    kind,
    kindName: c.kind,
    param,
    swingDims,
    scale,
    column,
    dims,
    axis,
    e1,
    e2,
    node: Number.isInteger(c.node) ? c.node : null,
    nodeName: typeof c.node_name === 'string' ? c.node_name : null,
    target: Number.isInteger(c.target) ? c.target : null,
    rest,
  };
}

function parseFalloff(f, n, C) {
  if (f === null || f === undefined) return null;
  if (typeof f !== 'object') fail('drivers.falloff must be null or an object');
  if (!Array.isArray(f.radii) || f.radii.length !== n) fail(`drivers.falloff.radii must have ${n} entries`);
  const radii = new Float64Array(n);
  // version 2: numbers only, with radius_modes ("radius" | "all" | "none") beside them
  const modes = Array.isArray(f.radius_modes) ? f.radius_modes : null;
  if (modes !== null && modes.length !== n) fail(`drivers.falloff.radius_modes must have ${n} entries`);
  for (let k = 0; k < n; k++) {
    const v = modes !== null && modes[k] !== 'radius' ? modes[k] : f.radii[k];
    // version 1 encodes +inf ("covers everything") and -inf ("covers nothing": rest) as text
    if (v === 'all') radii[k] = Infinity;
    else if (v === 'none') radii[k] = -Infinity;
    else radii[k] = finiteNumber(v, `drivers.falloff.radii[${k}]`);
  }
  const widths = vector(f.widths, n, 'drivers.falloff.widths');
  let restShare = null;
  if (f.rest_share !== undefined && f.rest_share !== null) {
    const s = vector(f.rest_share, 2, 'drivers.falloff.rest_share');
    restShare = new Float64Array([s[0], s[1], finiteNumber(f.rest_power, 'drivers.falloff.rest_power')]);
  }
  // the rest share's per-control metric weights a_c (absent: the kernel's own distances)
  let restMetric = null;
  if (restShare !== null && f.rest_metric !== undefined && f.rest_metric !== null) {
    restMetric = vector(f.rest_metric, C, 'drivers.falloff.rest_metric');
    // > 0: a zero weight makes the fade jump beside an example that moves only that
    // control; divided by the largest: the fade is unchanged (rho is homogeneous of degree
    // 0 in the weights; psdbake writes max 1) and a file's 1e308 cannot overflow
    if (!restMetric.every((v) => v > 0)) fail('drivers.falloff.rest_metric must be finite weights > 0');
    let top = 0;
    for (const v of restMetric) top = Math.max(top, v);
    for (let c = 0; c < restMetric.length; c++) restMetric[c] /= top;
  }
  return { radii, widths, restShare, restMetric };
}

function parseTestVectors(list, controls, n, m) {
  if (list === undefined || list === null) return [];
  if (!Array.isArray(list)) fail('drivers.test_vectors must be a list');
  return list.map((v, i) => {
    const where = `drivers.test_vectors[${i}]`;
    if (!Array.isArray(v.inputs) || v.inputs.length !== controls.length) fail(`${where}.inputs must have one entry per control`);
    const size = controls.reduce((s, c) => s + INPUT_SIZE[c.kind], 0);
    const inputs = new Float64Array(size);
    let o = 0;
    controls.forEach((c, j) => {
      inputs.set(vector(v.inputs[j], INPUT_SIZE[c.kind], `${where}.inputs[${j}]`), o);
      o += INPUT_SIZE[c.kind];
    });
    return {
      name: String(v.name),
      inputs,
      cardinal: vector(v.cardinal, n, `${where}.cardinal`),
      weights: vector(v.weights, m, `${where}.weights`),
    };
  });
}

/**
 * Read and validate a `mesh.extras.psdbake` block (the whole block, with `version`, or
 * only its `drivers` member together with `{version}` in `options`) into the normalised
 * form the evaluator runs on. The ONLY function that knows the file format: a new block
 * version is a change here.
 */
export function parseBlock(block) {
  if (block === null || typeof block !== 'object') fail('the block must be an object (mesh.extras.psdbake)');
  const version = block.version;
  if (!SUPPORTED_VERSIONS.includes(version)) {
    fail(`block version ${JSON.stringify(version)} is not supported (this runtime reads version ${SUPPORTED_VERSIONS.join(', ')}; update psdbake-runtime)`);
  }
  const d = block.drivers;
  if (d === null || typeof d !== 'object') fail('the block has no drivers object');
  if (!Array.isArray(d.controls) || d.controls.length === 0) fail('drivers.controls must be a non-empty list');
  const controls = [];
  let column = 0;
  d.controls.forEach((c, i) => {
    const parsed = parseControl(c, i, column);
    column += parsed.dims;
    controls.push(parsed);
  });
  const D = column;
  const N = Array.isArray(d.features) ? d.features.length : fail('drivers.features must be a list');
  if (N < 1) fail('drivers.features has no examples');
  const R = Array.isArray(d.powers) ? d.powers.length : fail('drivers.powers must be a list');
  const E = d.target_weights;
  if (!Array.isArray(E) || E.length !== N) fail(`drivers.target_weights must have ${N} rows`);
  const M = N && Array.isArray(E[0]) ? E[0].length : 0;
  const targets = block.targets || { first: 0, count: 0, names: [] };
  if (targets.count !== undefined && targets.count !== M) fail(`targets.count ${targets.count} but target_weights has ${M} columns`);
  const sigma = finiteNumber(d.sigma, 'drivers.sigma');
  if (!(sigma > 0)) fail('drivers.sigma must be positive');
  const powers = new Int32Array(R * D);
  for (let r = 0; r < R; r++) {
    if (!Array.isArray(d.powers[r]) || d.powers[r].length !== D) fail(`drivers.powers[${r}] must have ${D} entries`);
    for (let j = 0; j < D; j++) {
      const p = d.powers[r][j];
      if (!Number.isInteger(p) || p < 0) fail(`drivers.powers[${r}][${j}] must be a non-negative integer`);
      powers[r * D + j] = p;
    }
  }
  const parsed = {
    version,
    method: block.method,
    encoding: block.encoding || 'targets',
    targets: { first: targets.first || 0, count: M, names: (targets.names || []).slice() },
    controls,
    N,
    D,
    R,
    M,
    kernel: choice(KERNELS, d.kernel, 'drivers.kernel'),
    kernelName: d.kernel,
    sigma,
    clamp: d.clamp === true || d.clamp === 1, // version 2 may come back 0/1 from a DCC
    normalize: choice(NORMALIZE, d.normalize, 'drivers.normalize'),
    features: matrix(d.features, N, D, 'drivers.features'),
    matrix: matrix(d.matrix, N, N, 'drivers.matrix'),
    powers,
    polyMatrix: matrix(d.poly_matrix, R, N, 'drivers.poly_matrix'),
    targetWeights: matrix(E, N, M, 'drivers.target_weights'),
    falloff: parseFalloff(d.falloff, N, controls.length),
    examples: (d.examples || []).map(String),
    restIndex: Number.isInteger(d.rest_index) && d.rest_index >= 0 ? d.rest_index : null, // v2: -1
    // version 2: w = c E + o (output.weights: unit); version 1: o = 0
    targetOffset: d.target_offset === undefined ? new Float64Array(M) : vector(d.target_offset, M, 'drivers.target_offset'),
  };
  if (typeof d.clamp !== 'boolean' && d.clamp !== 0 && d.clamp !== 1) fail('drivers.clamp must be true or false');
  parsed.testVectors = parseTestVectors(d.test_vectors, controls, N, M);
  return parsed;
}

// ------------------------------------------------------------------------ numeric helpers
// Each mirrors a psdbake.psd function; `o` is an output offset into a Float64Array. None
// takes or returns a number: a double passed to or returned from a function V8 does not
// inline is boxed (a heap allocation per call). Arguments come in IN[...], scalar results
// go out in OUT[0], vectors into the given Float64Array at offset `o`; integers (Smis) are
// passed freely.
const IN = new Float64Array(4);
const OUT = new Float64Array(1);

// atan(x) for 0 <= x <= 1: fdlibm's s_atan.c (V8's Math.atan is the same code, so the
// results are the same bits), written in JavaScript so that the optimising compiler
// inlines it into the distance loop instead of calling out per example. With p > 0 and
// m >= 0 (as in the geodesic angle, where m <= p), fdlibm's atan2(m, p) is atan(m / p).
const AT = [3.33333333333329318027e-01, -1.99999999998764832476e-01, 1.42857142725034663711e-01,
  -1.11111104054623557880e-01, 9.09088713343650656196e-02, -7.69187620504482999495e-02,
  6.66107313738753120669e-02, -5.83357013379057348645e-02, 4.97687799461593236017e-02,
  -3.65315727442169155270e-02, 1.62858201153657823623e-02];
const [AT0, AT1, AT2, AT3, AT4, AT5, AT6, AT7, AT8, AT9, AT10] = AT;
function atan01(x) {
  let hi = 0, lo = 0, reduced = false;
  if (x >= 0.4375) {
    reduced = true;
    if (x < 0.6875) { hi = 4.63647609000806093515e-01; lo = 2.26987774529616870924e-17; x = (2 * x - 1) / (2 + x); }
    else { hi = 7.85398163397448278999e-01; lo = 3.06161699786838301793e-17; x = (x - 1) / (x + 1); }
  } else if (x < 3.725290298461914e-9) return x; // 2^-28: atan(x) = x to the last bit
  const z = x * x, w = z * z;
  const s1 = z * (AT0 + w * (AT2 + w * (AT4 + w * (AT6 + w * (AT8 + w * AT10)))));
  const s2 = w * (AT1 + w * (AT3 + w * (AT5 + w * (AT7 + w * AT9))));
  return reduced ? hi - ((x * (s1 + s2) - lo) - x) : x - x * (s1 + s2);
}

// numpy's sinc(x) = sin(pi x) / (pi x), 1 at 0 (numpy evaluates pi * 1e-20 there), inlined
// below as: y = PI * (x === 0 ? 1e-20 : x); Math.sin(y) / y

// psdbake.psd.quaternions._quat_log: rotation vector of the unit quaternion IN, canonical
// w >= 0
function quatLog(out, o) {
  let x = IN[0], y = IN[1], z = IN[2], w = IN[3];
  if (w < 0) { x = -x; y = -y; z = -z; w = -w; }
  const s = Math.sqrt(x * x + y * y + z * z);
  const angle = 2 * Math.atan2(s, w);
  const f = s > SMALL ? angle / s : 2 / Math.max(w, 0.5);
  out[o] = x * f; out[o + 1] = y * f; out[o + 2] = z * f;
}

// psdbake.psd.quaternions._quat_exp of the rotation vector IN
function quatExp(out, o) {
  const rx = IN[0], ry = IN[1], rz = IN[2];
  const angle = Math.sqrt(rx * rx + ry * ry + rz * rz);
  const half = 0.5 * angle;
  const xh = half / PI;
  const yh = PI * (xh === 0 ? 1e-20 : xh);
  const k = 0.5 * (Math.sin(yh) / yh);
  out[o] = rx * k; out[o + 1] = ry * k; out[o + 2] = rz * k; out[o + 3] = Math.cos(half);
}

// psdbake.psd.quaternions._rotate_by_rotvec: Rodrigues, t rotated by the rotation vector IN
function rotateByRotvec(t, out, o) {
  const rx = IN[0], ry = IN[1], rz = IN[2];
  const angle = Math.sqrt(rx * rx + ry * ry + rz * rz);
  const x1 = angle / PI;
  const y1 = PI * (x1 === 0 ? 1e-20 : x1);
  const sinOver = Math.sin(y1) / y1;
  const x2 = angle / (2 * PI);
  const y2 = PI * (x2 === 0 ? 1e-20 : x2);
  const h = Math.sin(y2) / y2;
  const omc = 0.5 * h * h;
  const rt = rx * t[0] + ry * t[1] + rz * t[2];
  const c = Math.cos(angle);
  out[o] = t[0] * c + sinOver * (ry * t[2] - rz * t[1]) + omc * rx * rt;
  out[o + 1] = t[1] * c + sinOver * (rz * t[0] - rx * t[2]) + omc * ry * rt;
  out[o + 2] = t[2] * c + sinOver * (rx * t[1] - ry * t[0]) + omc * rz * rt;
}

// psdbake.psd.quaternions._geodesic_angle between quaternions a[ao..] and b[bo..], into OUT
function geodesic(a, ao, b, bo) {
  const dot = a[ao] * b[bo] + a[ao + 1] * b[bo + 1] + a[ao + 2] * b[bo + 2] + a[ao + 3] * b[bo + 3];
  const s = dot < 0 ? -1 : 1;
  let mm = 0;
  let pp = 0;
  for (let i = 0; i < 4; i++) {
    const m = a[ao + i] - s * b[bo + i];
    const p = a[ao + i] + s * b[bo + i];
    mm += m * m;
    pp += p * p;
  }
  OUT[0] = 4 * Math.atan2(Math.sqrt(mm), Math.sqrt(pp));
}

// psdbake.psd.quaternions._angle_between of unit vectors, into OUT
function angleBetween(a, ao, b, bo) {
  const cx = a[ao + 1] * b[bo + 2] - a[ao + 2] * b[bo + 1];
  const cy = a[ao + 2] * b[bo] - a[ao] * b[bo + 2];
  const cz = a[ao] * b[bo + 1] - a[ao + 1] * b[bo];
  const dot = a[ao] * b[bo] + a[ao + 1] * b[bo + 1] + a[ao + 2] * b[bo + 2];
  OUT[0] = Math.atan2(Math.sqrt(cx * cx + cy * cy + cz * cz), dot);
}

// phi[k] = kernel(r[k] / sigma[0]) for k < n (psdbake.psd.kernels)
function kernelInto(code, r, sigma, phi, n) {
  for (let k = 0; k < n; k++) {
    const rho = r[k] / sigma[0];
    let v;
    switch (code) {
      case 0: v = Math.exp(-0.5 * rho * rho); break;
      case 1: v = 1 / Math.sqrt(1 + rho * rho); break;
      case 2: v = 1 / (1 + rho * rho); break;
      case 3: {
        const t = Math.max(1 - rho, 0);
        const t2 = t * t;
        v = t2 * t2 * (4 * rho + 1);
        break;
      }
      case 4: v = -Math.sqrt(1 + rho * rho); break;
      case 5: v = -rho; break;
      case 6: v = rho * rho * Math.log(rho > 0 ? rho : 1); break;
      case 7: v = rho * rho * rho; break;
      default: { const r2 = rho * rho; v = -(r2 * r2 * rho); }
    }
    phi[k] = v;
  }
}

// ------------------------------------------------------------------------ the driver

/**
 * A live evaluator of one bake's drivers. Fill `inputs` (per control, in control order:
 * a rotation control's node LOCAL rotation x, y, z, w; a translation control's node local
 * translation x, y, z; a scalar control's morph weight of its `target`), call `update()`,
 * read `weights` (psdbake's M targets, in the order of `targets.names`) and `cardinal`
 * (the N example weights). Nothing is allocated per call.
 */
// psdbake.psd.solve.postprocess of one weight row c (N): clamp, then normalize (0 none,
// 1 always, 2 above_one, 3 bounded: soft_max_one, a C1 max(1, s)). The Driver and WpsdRows
// share it, so the live drivers and the GPU rows cannot drift apart.
function postprocess(c, N, clamp, normalize) {
  if (clamp) for (let j = 0; j < N; j++) c[j] = Math.min(Math.max(c[j], 0), 1);
  if (normalize === 0) return;
  if (normalize === 3) {
    let s = 0;
    for (let j = 0; j < N; j++) s += Math.abs(c[j]);
    const u = s - 1;
    const m = u <= 0 ? 1 : u < 2 * BOUND_BAND ? 1 + (u * u) / (4 * BOUND_BAND) : s - BOUND_BAND;
    for (let j = 0; j < N; j++) c[j] /= m;
    return;
  }
  let total = 0;
  for (let j = 0; j < N; j++) total += c[j];
  let ok = Math.abs(total) > 1e-12;
  if (normalize === 2) ok = ok && total > 1;
  if (ok) for (let j = 0; j < N; j++) c[j] /= total;
}

// psdbake.psd.falloff.coverage at distances r (N) with the radii and widths from offset o,
// into out[0] (a double returned from a function V8 does not inline is boxed: one
// allocation per frame); the rest share's fade, when restShare is set, in out[1]
function coverageInto(out, r, radii, widths, restShare, o, N, rRest = null) {
  let prod = 1;
  let anyRest = false;
  for (let k = 0; k < N; k++) {
    const h = radii[o + k];
    let t;
    if (h === -Infinity) { t = 1; anyRest = true; } else if (Number.isFinite(h)) t = (r[k] - h) / widths[o + k];
    else t = -1;
    t = Math.min(Math.max(t, 0), 1);
    prod *= t * t * (3 - 2 * t);
  }
  let f = 1 - prod;
  if (restShare !== null && anyRest) {
    restShareFadeInto(out, rRest === null ? r : rRest, radii, restShare, o, N);
    f *= out[1];
  }
  out[0] = f;
}

// psdbake.psd.falloff.rest_share_fade at distances r (N), radii from offset o, into out[1]
// (r: the rest metric's distances when the block has rest_metric)
function restShareFadeInto(out, r, radii, restShare, o, N) {
  const a = restShare[0], b = restShare[1], p = restShare[2];
  let r0 = 0;
  let m = Infinity;
  for (let k = 0; k < N; k++) {
    if (radii[o + k] === -Infinity) r0 += r[k];
    else if (r[k] < m) m = r[k];
  }
  let near;
  if (!Number.isFinite(m)) near = Infinity;
  else if (m > 0) {
    let s = 0;
    for (let k = 0; k < N; k++) if (radii[o + k] !== -Infinity) s += Math.pow(m / r[k], p);
    near = m * Math.pow(s, -1 / p);
  } else near = m;
  const total = r0 + near;
  let rho = total > 0 ? r0 / total : 1;
  if (near === Infinity) rho = 0;
  const t = Math.min(Math.max((rho - a) / (b - a), 0), 1);
  out[1] = t * t * (3 - 2 * t);
}

export class Driver {
  constructor(block) {
    const spec = parseBlock(block);
    this.spec = spec;
    const { N, D, R, M, controls } = spec;
    this.controls = controls;
    this.targets = spec.targets;
    this.testVectors = spec.testVectors;
    this.inputOffsets = new Int32Array(controls.length);
    let size = 0;
    controls.forEach((c, i) => { this.inputOffsets[i] = size; size += INPUT_SIZE[c.kind]; });
    /** Packed local pose values, see the class comment. Starts at rest. */
    this.inputs = new Float64Array(size);
    this.restInputs = new Float64Array(size);
    controls.forEach((c, i) => this.restInputs.set(c.rest, this.inputOffsets[i]));
    this.inputs.set(this.restInputs);
    this.features = new Float64Array(D);
    this.distances = new Float64Array(N);
    this.cardinal = new Float64Array(N);
    this.weights = new Float64Array(M);
    this._sq = new Float64Array(N);
    this._phi = new Float64Array(N);
    this._poly = new Float64Array(R);
    this._xs = new Float64Array(D);
    this._tmp = new Float64Array(8);
    this._scalars = new Float64Array(2);
    // the rest share's joint-weighted metric (drivers.falloff.rest_metric): its squared
    // distances accumulate beside the kernel's, control by control
    this._restMetric = spec.falloff !== null ? spec.falloff.restMetric : null;
    this._sqRest = new Float64Array(this._restMetric === null ? 0 : N);
    this._rRest = new Float64Array(this._restMetric === null ? 0 : N);
    // per control, the examples grouped by their value of it (its feature columns, exactly)
    this._group = new Float64Array(N);
    this._groupOf = [];
    this._reps = [];
    for (const c of controls) {
      const seen = new Map();
      const groupOf = new Int32Array(N);
      const reps = [];
      for (let k = 0; k < N; k++) {
        const key = Array.from(spec.features.subarray(k * D + c.column, k * D + c.column + c.dims)).join(',');
        if (!seen.has(key)) { seen.set(key, reps.length); reps.push(k); }
        groupOf[k] = seen.get(key);
      }
      this._groupOf.push(groupOf);
      this._reps.push(Int32Array.from(reps));
    }
    // E's nonzeros by row (CSR) when at most half of it is nonzero (PSD: one per row)
    const E = spec.targetWeights;
    let nnz = 0;
    for (let i = 0; i < E.length; i++) if (E[i] !== 0) nnz++;
    this._eSparse = nnz <= E.length / 2;
    this._eStart = new Int32Array(N + 1);
    this._eCol = new Int32Array(nnz);
    this._eVal = new Float64Array(nnz);
    for (let k = 0, e = 0; k < N; k++) {
      for (let m = 0; m < M; m++) {
        const v = E[k * M + m];
        if (v !== 0) { this._eCol[e] = m; this._eVal[e] = v; e++; }
      }
      this._eStart[k + 1] = e;
    }
    this._sigma = new Float64Array([spec.sigma]);
    // Per rotation control, what step 3 needs of every example, computed once: the
    // quaternion (rotvec) or the rotated twist axis (swing, swing_twist).
    this._exampleQuat = controls.map((c) => (c.kind === 0 && c.param === 0 ? new Float64Array(N * 4) : null));
    this._exampleNorm2 = controls.map((c) => (c.kind === 0 && c.param === 0 ? new Float64Array(N) : null));
    this._exampleAxis = controls.map((c) => (c.kind === 0 && (c.param === 1 || c.param === 2) ? new Float64Array(N * 3) : null));
    const f = spec.features;
    controls.forEach((c, ci) => {
      for (let k = 0; k < N; k++) {
        const base = k * D + c.column;
        if (this._exampleQuat[ci]) {
          IN[0] = f[base] / c.scale; IN[1] = f[base + 1] / c.scale; IN[2] = f[base + 2] / c.scale;
          quatExp(this._exampleQuat[ci], 4 * k);
          const q = this._exampleQuat[ci];
          this._exampleNorm2[ci][k] = q[4 * k] ** 2 + q[4 * k + 1] ** 2 + q[4 * k + 2] ** 2 + q[4 * k + 3] ** 2;
        }
        if (this._exampleAxis[ci]) this._swingAxis(c, f, base, this._exampleAxis[ci], 3 * k);
      }
    });
  }

  /** Set every input to the control's rest value. */
  setRest() {
    this.inputs.set(this.restInputs);
  }

  // the twist axis rotated by the swing encoded in (scaled) features f[base..]
  _swingAxis(c, f, base, out, o) {
    const s = c.scale;
    if (c.swingDims === 3) {
      IN[0] = f[base] / s; IN[1] = f[base + 1] / s; IN[2] = f[base + 2] / s;
    } else {
      const a = f[base] / s;
      const b = f[base + 1] / s;
      IN[0] = a * c.e1[0] + b * c.e2[0];
      IN[1] = a * c.e1[1] + b * c.e2[1];
      IN[2] = a * c.e1[2] + b * c.e2[2];
    }
    rotateByRotvec(c.axis, out, o);
  }

  // steps 1-2 for one rotation control: scaled features into this.features
  _rotationFeatures(c, o) {
    const inp = this.inputs;
    const rest = c.rest;
    // q_rel = conj(q_rest) * q_local, both normalised (scipy's Rotation normalises)
    const rn = Math.sqrt(rest[0] * rest[0] + rest[1] * rest[1] + rest[2] * rest[2] + rest[3] * rest[3]);
    const ax = -rest[0] / rn, ay = -rest[1] / rn, az = -rest[2] / rn, aw = rest[3] / rn;
    let bx = inp[o], by = inp[o + 1], bz = inp[o + 2], bw = inp[o + 3];
    const bn = Math.sqrt(bx * bx + by * by + bz * bz + bw * bw);
    bx /= bn; by /= bn; bz /= bn; bw /= bn;
    let x = aw * bx + bw * ax + (ay * bz - az * by);
    let y = aw * by + bw * ay + (az * bx - ax * bz);
    let z = aw * bz + bw * az + (ax * by - ay * bx);
    let w = aw * bw - (ax * bx + ay * by + az * bz);
    const n = Math.sqrt(x * x + y * y + z * z + w * w);
    x /= n; y /= n; z /= n; w /= n;
    const f = this.features;
    const col = c.column;
    const s = c.scale;
    if (c.param === 0) {
      IN[0] = x; IN[1] = y; IN[2] = z; IN[3] = w;
      quatLog(f, col);
      f[col] *= s; f[col + 1] *= s; f[col + 2] *= s;
      return;
    }
    if (w < 0) { x = -x; y = -y; z = -z; w = -w; }
    if (c.param === 4) {
      f[col] = 2 * x * s; f[col + 1] = 2 * y * s; f[col + 2] = 2 * z * s; f[col + 3] = 2 * w * s;
      return;
    }
    // swing * twist decomposition about the twist axis t (Control._swing_twist)
    const t = c.axis;
    const vt = x * t[0] + y * t[1] + z * t[2];
    const norm = Math.sqrt(vt * vt + w * w); // np.hypot: no overflow possible for |q| = 1
    const degenerate = norm < SMALL;
    const tx = degenerate ? 0 : (vt / norm) * t[0];
    const ty = degenerate ? 0 : (vt / norm) * t[1];
    const tz = degenerate ? 0 : (vt / norm) * t[2];
    const tw = degenerate ? 1 : w / norm;
    let tau = degenerate ? 0 : 2 * Math.atan2(vt, w);
    if (tau <= -PI) tau = PI;
    if (c.param === 3) {
      f[col] = tau * s;
      return;
    }
    // swing = q * conj(twist)
    const cx = -tx, cy = -ty, cz = -tz, cw = tw;
    const sx = w * cx + cw * x + (y * cz - z * cy);
    const sy = w * cy + cw * y + (z * cx - x * cz);
    const sz = w * cz + cw * z + (x * cy - y * cx);
    const sw = w * cw - (x * cx + y * cy + z * cz);
    const tmp = this._tmp;
    IN[0] = sx; IN[1] = sy; IN[2] = sz; IN[3] = sw;
    quatLog(tmp, 0);
    if (c.swingDims === 3) {
      f[col] = tmp[0] * s; f[col + 1] = tmp[1] * s; f[col + 2] = tmp[2] * s;
    } else {
      const e1 = c.e1, e2 = c.e2;
      f[col] = (tmp[0] * e1[0] + tmp[1] * e1[1] + tmp[2] * e1[2]) * s;
      f[col + 1] = (tmp[0] * e2[0] + tmp[1] * e2[1] + tmp[2] * e2[2]) * s;
    }
    if (c.param === 1) f[col + c.swingDims] = tau * s;
  }

  // step 3 for one control: add its squared distance to every example into this._sq
  // step 3 for one control: add its squared distance to every example into this._sq. The
  // distance is computed once per distinct example value of the control (sculpted examples
  // leave most controls at rest: all those examples share one value) into _group, then
  // added to every example holding that value: the same numbers, fewer evaluations.
  _addSqDistances(c, ci) {
    const { N, D } = this.spec;
    const ex = this.spec.features;
    const f = this.features;
    const sq = this._sq;
    const g = this._group;
    const reps = this._reps[ci];
    const groupOf = this._groupOf[ci];
    const U = reps.length;
    const col = c.column;
    const dims = c.dims;
    const s = c.scale;
    const tmp = this._tmp;
    if (c.kind !== 0) {
      for (let u = 0; u < U; u++) {
        const k = reps[u];
        let acc = 0;
        for (let j = 0; j < dims; j++) { const d = f[col + j] - ex[k * D + col + j]; acc += d * d; }
        g[u] = acc;
      }
    } else if (c.param === 4) {
      for (let u = 0; u < U; u++) {
        const k = reps[u];
        let minus = 0, plus = 0;
        for (let j = 0; j < 4; j++) {
          const a = f[col + j], b = ex[k * D + col + j];
          minus += (a - b) * (a - b);
          plus += (a + b) * (a + b);
        }
        g[u] = Math.min(minus, plus);
      }
    } else if (c.param === 0) {
      IN[0] = f[col] / s; IN[1] = f[col + 1] / s; IN[2] = f[col + 2] / s;
      quatExp(tmp, 0);
      const eq = this._exampleQuat[ci];
      const en = this._exampleNorm2[ci];
      const ax = tmp[0], ay = tmp[1], az = tmp[2], aw = tmp[3];
      const na = ax * ax + ay * ay + az * az + aw * aw;
      const s2 = s * s;
      // the geodesic angle (psdbake.psd.quaternions._geodesic_angle) to every example,
      // 4 atan2(|a - sb|, |a + sb|), written out here: the hot loop of a frame (N x C).
      // |a + sb|^2 = 2 (|a|^2 + |b|^2) - |a - sb|^2 (>= 2: no cancellation), and fdlibm's
      // atan2(m, p) = atan(m / p) for p > 0, m >= 0.
      for (let u = 0; u < U; u++) {
        const k = reps[u];
        const o = 4 * k;
        const bx = eq[o], by = eq[o + 1], bz = eq[o + 2], bw = eq[o + 3];
        const sg = ax * bx + ay * by + az * bz + aw * bw < 0 ? -1 : 1;
        const mx = ax - sg * bx, my = ay - sg * by, mz = az - sg * bz, mw = aw - sg * bw;
        const mm = mx * mx + my * my + mz * mz + mw * mw;
        const theta = 4 * atan01(Math.sqrt(mm / (2 * (na + en[k]) - mm)));
        g[u] = s2 * (theta * theta);
      }
    } else {
      const hasSwing = c.param === 1 || c.param === 2;
      const hasTwist = c.param === 1 || c.param === 3;
      if (hasSwing) this._swingAxis(c, f, col, tmp, 4);
      const ea = this._exampleAxis[ci];
      const last = col + dims - 1;
      for (let u = 0; u < U; u++) {
        const k = reps[u];
        let total = 0;
        if (hasSwing) { angleBetween(tmp, 4, ea, 3 * k); total += OUT[0] * OUT[0]; }
        if (hasTwist) {
          // psdbake.psd.quaternions._wrap_abs: |d| wrapped to [0, pi]; numpy's remainder
          // takes the divisor's sign
          let m = (f[last] / s - ex[k * D + last] / s + PI) % (2 * PI);
          if (m !== 0 && m < 0) m += 2 * PI;
          const t = Math.abs(m - PI);
          total += t * t;
        }
        g[u] = total * (s * s);
      }
    }
    for (let k = 0; k < N; k++) sq[k] += g[groupOf[k]];
    const rw = this._restMetric;
    if (rw !== null) {
      const a = rw[ci];
      const sr = this._sqRest;
      for (let k = 0; k < N; k++) sr[k] += a * g[groupOf[k]];
    }
  }

  // steps 1-2 at the current `inputs`: the scaled features into this.features
  _features() {
    const controls = this.controls;
    const f = this.features;
    const inp = this.inputs;
    for (let ci = 0; ci < controls.length; ci++) {
      const c = controls[ci];
      const o = this.inputOffsets[ci];
      if (c.kind === 0) this._rotationFeatures(c, o);
      else for (let j = 0; j < c.dims; j++) f[c.column + j] = (inp[o + j] - c.rest[j]) * c.scale;
    }
  }

  /**
   * Steps 1-3 per control at the current `inputs`: `out[c * N + k]` = the squared
   * distance on control c alone to example k (feature units squared; what WPSD weighs per
   * vertex row). `out`: a Float64Array(C * N). Returns `out`.
   */
  controlSqDistances(out) {
    const { N } = this.spec;
    const controls = this.controls;
    const sq = this._sq;
    this._features();
    for (let ci = 0; ci < controls.length; ci++) {
      sq.fill(0);
      this._addSqDistances(controls[ci], ci);
      for (let k = 0; k < N; k++) out[ci * N + k] = sq[k];
    }
    return out;
  }

  /** Evaluate at the current `inputs`; returns `weights` (also fills `cardinal`). */
  update() {
    const spec = this.spec;
    const { N, D, R, M, controls } = spec;
    const f = this.features;
    // steps 1-2: features
    this._features();
    // step 3: distances and kernel
    const sq = this._sq;
    sq.fill(0);
    this._sqRest.fill(0);
    for (let ci = 0; ci < controls.length; ci++) this._addSqDistances(controls[ci], ci);
    const r = this.distances;
    const phi = this._phi;
    const sigma = spec.sigma;
    for (let k = 0; k < N; k++) r[k] = Math.sqrt(sq[k]);
    kernelInto(spec.kernel, r, this._sigma, phi, N);
    // step 4: c = phi A + p(x / sigma) B
    const c = this.cardinal;
    const A = spec.matrix;
    c.fill(0);
    for (let k = 0; k < N; k++) {
      const pk = phi[k];
      if (pk === 0) continue; // compact kernels: the same sums without the zero terms
      const row = k * N;
      for (let j = 0; j < N; j++) c[j] += pk * A[row + j];
    }
    if (R > 0) {
      const xs = this._xs;
      for (let j = 0; j < D; j++) xs[j] = f[j] / sigma;
      const P = spec.powers;
      const B = spec.polyMatrix;
      const poly = this._poly;
      for (let q = 0; q < R; q++) {
        let m = 1;
        for (let j = 0; j < D; j++) {
          const p = P[q * D + j];
          if (p !== 0) m *= p === 1 ? xs[j] : Math.pow(xs[j], p);
        }
        poly[q] = m;
      }
      // numpy adds the whole tail product to c at once: sum it first
      for (let j = 0; j < N; j++) {
        let acc = 0;
        for (let q = 0; q < R; q++) acc += poly[q] * B[q * N + j];
        c[j] += acc;
      }
    }
    postprocess(c, N, spec.clamp, spec.normalize);
    if (spec.falloff !== null) {
      const { radii, widths, restShare } = spec.falloff;
      let rRest = null;
      if (this._restMetric !== null) {
        rRest = this._rRest;
        for (let k = 0; k < N; k++) rRest[k] = Math.sqrt(this._sqRest[k]);
      }
      coverageInto(this._scalars, r, radii, widths, restShare, 0, N, rRest);
      const cov = this._scalars[0];
      for (let j = 0; j < N; j++) c[j] *= cov;
    }
    // step 5: w = c E + o
    const w = this.weights;
    w.fill(0);
    if (this._eSparse) { // PSD: one 1 per row; the same sums, the zero terms skipped
      const start = this._eStart, col = this._eCol, val = this._eVal;
      for (let k = 0; k < N; k++) {
        const ck = c[k];
        if (ck === 0) continue;
        for (let e = start[k]; e < start[k + 1]; e++) w[col[e]] += ck * val[e];
      }
      for (let m = 0; m < M; m++) w[m] += spec.targetOffset[m];
      return w;
    }
    const E = spec.targetWeights;
    for (let k = 0; k < N; k++) {
      const ck = c[k];
      if (ck === 0) continue;
      const row = k * M;
      for (let m = 0; m < M; m++) w[m] += ck * E[row + m];
    }
    for (let m = 0; m < M; m++) w[m] += spec.targetOffset[m];
    return w;
  }

  /**
   * Check this runtime against the block's `test_vectors` (written by psdbake at bake
   * time): returns {ok, count, maxError, failures: [{name, maxError}]}. The inputs are
   * restored afterwards.
   */
  selfTest(tolerance = 1e-9) {
    const saved = Float64Array.from(this.inputs);
    const failures = [];
    let maxError = 0;
    for (const v of this.testVectors) {
      this.inputs.set(v.inputs);
      this.update();
      let err = 0;
      for (let m = 0; m < v.weights.length; m++) err = Math.max(err, Math.abs(this.weights[m] - v.weights[m]));
      for (let k = 0; k < v.cardinal.length; k++) err = Math.max(err, Math.abs(this.cardinal[k] - v.cardinal[k]));
      if (!(err <= tolerance)) failures.push({ name: v.name, maxError: err });
      maxError = Math.max(maxError, Number.isNaN(err) ? Infinity : err);
    }
    this.inputs.set(saved);
    this.update();
    return { ok: failures.length === 0 && this.testVectors.length > 0, count: this.testVectors.length, maxError, failures };
  }
}

// ------------------------------------------------------------------------ exact WPSD (gpu)

/** The `extras.psdbake.gpu` versions this runtime reads (docs/drivers-format.md). */
export const SUPPORTED_GPU_VERSIONS = Object.freeze([1]);

/**
 * Exact WPSD at the live pose, the part a CPU does per frame (`output.live: gpu`,
 * docs/drivers-format.md "Exact WPSD on the GPU"): from the driver's per-control distances
 * (C x N), every unique skin-weight row's example weights c_u (U x N: kernel, cardinal
 * form, clamp, normalize, falloff), as psdbake.psd.wpsd.live.row_weights does. A vertex i
 * then moves by sum_k c_{u(i),k} d_ik (the shader's part, runtime/js/three.js).
 *
 * `block`: `extras.psdbake` (with `gpu`); `rows`: the `gpu.accessors.rows` accessor's
 * floats (U * L pairs of float32 part and rest). `update()` evaluates at the driver's
 * current `inputs` into `table` (Float64Array U * N, row-major), `limitScale` (U: each
 * row's bound limit multiple 1 + (F - 1) n_u between the examples, `gpu.between_factor` /
 * `between_share`; all 1 without them), `share` (U: n_u itself, for the limit that
 * follows the examples' posed lengths, `gpu.length_factor` / `length_floor`: `lengths`)
 * and `table32` (the float32 copy of the table, then with `between` the U multiples, then
 * with `lengths` the U shares: the texture's data). Nothing is allocated per call.
 */
export class WpsdRows {
  constructor(driver, block, rows) {
    const gpu = block && block.gpu;
    if (gpu === null || typeof gpu !== 'object') fail('the block has no gpu section (bake with output.live: gpu)');
    if (!SUPPORTED_GPU_VERSIONS.includes(gpu.version)) fail(`gpu.version ${JSON.stringify(gpu.version)} is not one this runtime reads (${SUPPORTED_GPU_VERSIONS.join(', ')})`);
    const N = driver.spec.N;
    const C = driver.controls.length;
    if (gpu.example_count !== N || gpu.control_count !== C) fail(`gpu: ${gpu.example_count} examples x ${gpu.control_count} controls, the drivers have ${N} x ${C}`);
    const U = gpu.row_count;
    if (!Number.isInteger(U) || U < 1) fail('gpu.row_count must be a positive integer');
    const L = C + 1 + N * N + 4 * N;
    if (!rows || rows.length !== 2 * U * L) fail(`gpu rows accessor must hold ${2 * U * L} floats, got ${rows ? rows.length : 'none'}`);
    this.driver = driver;
    this.U = U; this.N = N; this.C = C;
    // the rest example's corrective is zero: not stored; K entries a vertex (example k of
    // stored entry j: j, or j + 1 from the rest index on)
    const rest = gpu.rest_index === undefined ? -1 : gpu.rest_index;
    if (!Number.isInteger(rest) || rest < -1 || rest >= N) fail(`gpu.rest_index must be -1 or an example index, got ${JSON.stringify(gpu.rest_index)}`);
    this.rest = rest;
    this.K = rest >= 0 ? N - 1 : N;
    this.kernel = choice(KERNELS, gpu.kernel, 'gpu.kernel');
    this.normalize = choice(NORMALIZE, gpu.normalize, 'gpu.normalize');
    this.clamp = gpu.clamp === true;
    this.falloff = gpu.falloff === true;
    this.bound = gpu.bound === true;
    // the bound's limit between the examples, b_i (1 + (F - 1) n_u): issue 26 (absent: b_i)
    this.between = null;
    if (gpu.between_factor !== undefined || gpu.between_share !== undefined) {
      const f = finiteNumber(gpu.between_factor, 'gpu.between_factor');
      const sh = finiteNumber(gpu.between_share, 'gpu.between_share');
      if (!(f >= 1) || !(sh >= 0 && sh < 1)) fail(`gpu.between_factor must be >= 1 and gpu.between_share in [0, 1), got ${f}, ${sh}`);
      if (!this.falloff || !this.bound) fail('gpu.between_factor needs gpu.falloff and gpu.bound true');
      this.between = new Float64Array([f, sh]);
    }
    // ... deep between them also following the examples' posed lengths (absent: not)
    this.lengths = null;
    if (gpu.length_factor !== undefined || gpu.length_floor !== undefined) {
      const g = finiteNumber(gpu.length_factor, 'gpu.length_factor');
      const r = finiteNumber(gpu.length_floor, 'gpu.length_floor');
      if (!(g > 0) || !(r >= 0 && r <= 1)) fail(`gpu.length_factor must be > 0 and gpu.length_floor in [0, 1], got ${g}, ${r}`);
      if (!this.between || !gpu.accessors || gpu.accessors.lengths === undefined) fail('gpu.length_factor needs gpu.between_factor and a lengths accessor');
      this.lengths = new Float64Array([g, r]);
    }
    this.restShare = null;
    if (this.falloff && gpu.rest_share !== undefined) {
      const sh = vector(gpu.rest_share, 2, 'gpu.rest_share');
      this.restShare = new Float64Array([sh[0], sh[1], finiteNumber(gpu.rest_power, 'gpu.rest_power')]);
    }
    this.w = new Float64Array(U * C);
    this.sigma = new Float64Array(U);
    this.A = new Float64Array(U * N * N);
    this.b = new Float64Array(U * N);
    this.radii = new Float64Array(U * N);
    this.widths = new Float64Array(U * N);
    for (let u = 0; u < U; u++) {
      let o = u * L;
      const at = (j) => rows[2 * (o + j)] + rows[2 * (o + j) + 1]; // float32 part + rest, in float64
      for (let c = 0; c < C; c++) this.w[u * C + c] = at(c);
      this.sigma[u] = at(C);
      o += C + 1;
      for (let j = 0; j < N * N; j++) this.A[u * N * N + j] = at(j);
      o += N * N;
      for (let k = 0; k < N; k++) {
        this.b[u * N + k] = at(k);
        const mode = at(3 * N + k);
        this.radii[u * N + k] = mode === 1 ? Infinity : mode === 2 ? -Infinity : at(N + k);
        this.widths[u * N + k] = at(2 * N + k);
      }
    }
    this.sq = new Float64Array(C * N);
    this.table = new Float64Array(U * N);
    // per row the limit's multiple 1 + (F - 1) n_u (all 1 without a between bound); the
    // texture's data: the U x N table, then (with a between bound) the U multiples
    this.limitScale = new Float64Array(U).fill(1);
    this.share = new Float64Array(U);
    this.table32 = new Float32Array(U * N + (this.between ? U : 0) + (this.lengths ? U : 0));
    this._r = new Float64Array(N);
    this._phi = new Float64Array(N);
    this._sig = new Float64Array(1);
    this._c = new Float64Array(N);
    this._f = new Float64Array(2); // coverage, rest share (doubles returned box: written here)
  }

  /** The U x N table at the driver's current `inputs`; returns `table`. */
  update() {
    const { U, N, C } = this;
    const sq = this.driver.controlSqDistances(this.sq);
    const r = this._r, phi = this._phi, c = this._c, sig = this._sig;
    const A = this.A, table = this.table;
    for (let u = 0; u < U; u++) {
      for (let k = 0; k < N; k++) {
        let acc = 0;
        for (let ci = 0; ci < C; ci++) acc += sq[ci * N + k] * this.w[u * C + ci];
        r[k] = Math.sqrt(Math.max(acc, 0));
      }
      sig[0] = this.sigma[u];
      kernelInto(this.kernel, r, sig, phi, N);
      const base = u * N * N;
      for (let j = 0; j < N; j++) c[j] = 0;
      for (let k = 0; k < N; k++) {
        const pk = phi[k];
        if (pk === 0) continue;
        const row = base + k * N;
        for (let j = 0; j < N; j++) c[j] += pk * A[row + j];
      }
      for (let j = 0; j < N; j++) c[j] += this.b[u * N + j];
      postprocess(c, N, this.clamp, this.normalize);
      let f = 1;
      if (this.falloff) {
        coverageInto(this._f, r, this.radii, this.widths, this.restShare, u * N, N);
        f = this._f[0];
      }
      for (let j = 0; j < N; j++) {
        const v = c[j] * f;
        table[u * N + j] = v;
        this.table32[u * N + j] = v;
      }
      if (this.between) {
        // psdbake.psd.bound.between_share: the coverage's fade, inner radius s h, width (1 - s) h
        const sh = this.between[1];
        let prod = 1;
        for (let k = 0; k < N; k++) {
          const h = this.radii[u * N + k];
          let t;
          if (h === -Infinity) t = 1; else if (Number.isFinite(h)) t = (r[k] - sh * h) / ((1 - sh) * h);
          else t = -1;
          t = Math.min(Math.max(t, 0), 1);
          prod *= t * t * (3 - 2 * t);
        }
        const m = 1 + (this.between[0] - 1) * (1 - prod);
        this.limitScale[u] = m;
        this.share[u] = 1 - prod;
        this.table32[U * N + u] = m;
        if (this.lengths) this.table32[U * N + U + u] = 1 - prod;
      }
    }
    return table;
  }

}

/**
 * psdbake's exact WPSD correctives of every vertex at the driver's current pose, on the
 * CPU (the shader's sum, in float64: a reference and a fallback). `rows` a WpsdRows
 * (updated here), `vertex` / `positions` the gpu accessors' floats (V x 2, V K x 3: the
 * examples but the rest one, `rows.K` of them);
 * `linear` (optional, V x 9 row-major) each vertex's LBS linear part for the bound (its
 * limit b_i times the row's `limitScale`, looser between the examples; with
 * `rows.lengths`, deep between them at most max(G l_i, R b_i), l_i = sum_k c b_ik from
 * `lengths`, the gpu lengths accessor's floats, V K: psdbake.psd.bound.between_limit);
 * writes `out` (V x 3). Returns `out`.
 */
export function wpsdDeltas(rows, vertex, positions, out, linear, lengths) {
  const table = rows.update();
  const { N, K, rest } = rows;
  const V = vertex.length / 2;
  const follow = linear && rows.bound && rows.lengths;
  if (follow && (!lengths || lengths.length !== V * K)) fail(`wpsdDeltas: the gpu lengths accessor's ${V * K} floats are needed (gpu.length_factor)`);
  for (let i = 0; i < V; i++) {
    const u = Math.round(vertex[2 * i]);
    let x = 0, y = 0, z = 0, l = 0;
    for (let j = 0; j < K; j++) {
      const ck = table[u * N + (rest >= 0 && j >= rest ? j + 1 : j)];
      if (ck === 0) continue;
      const t = 3 * (i * K + j);
      x += ck * positions[t]; y += ck * positions[t + 1]; z += ck * positions[t + 2];
      if (follow) l += ck * lengths[i * K + j];
    }
    const b = vertex[2 * i + 1];
    let limit = b * rows.limitScale[u];
    if (follow) {
      // psdbake.psd.bound.between_limit: B + n min(max(G l, R b) - B, 0)
      const rule = Math.max(rows.lengths[0] * l, rows.lengths[1] * b);
      limit += rows.share[u] * Math.min(rule - limit, 0);
    }
    if (linear && rows.bound && limit > 0) {
      const L = 9 * i;
      const mx = linear[L] * x + linear[L + 1] * y + linear[L + 2] * z;
      const my = linear[L + 3] * x + linear[L + 4] * y + linear[L + 5] * z;
      const mz = linear[L + 6] * x + linear[L + 7] * y + linear[L + 8] * z;
      const s = Math.sqrt(mx * mx + my * my + mz * mz) / limit;
      const d = s - 1;
      const m = d <= 0 ? 1 : d < 2 * BOUND_BAND ? 1 + (d * d) / (4 * BOUND_BAND) : s - BOUND_BAND;
      x /= m; y /= m; z /= m;
    }
    out[3 * i] = x; out[3 * i + 1] = y; out[3 * i + 2] = z;
  }
  return out;
}

/** A Driver for a `mesh.extras.psdbake` block. */
export function createDriver(block) {
  return new Driver(block);
}

/**
 * Weights at packed local inputs (see Driver): copies `inputs` into the driver, evaluates
 * and returns `out` (a Float64Array(M), allocated when omitted) filled with the weights.
 */
export function evaluate(driver, inputs, out) {
  driver.inputs.set(inputs);
  const w = driver.update();
  const result = out || new Float64Array(w.length);
  result.set(w);
  return result;
}

/** `driver.selfTest(tolerance)` for a Driver or a block. */
export function selfTest(driverOrBlock, tolerance = 1e-9) {
  const driver = driverOrBlock instanceof Driver ? driverOrBlock : createDriver(driverOrBlock);
  return driver.selfTest(tolerance);
}

/**
 * Every `mesh.extras.psdbake` block of a parsed glTF JSON: [{mesh, block}] (mesh index).
 * Engines that drop mesh extras (Babylon.js keeps extras only on nodes, cameras,
 * materials and animations) read them from the JSON with this.
 */
export function findBlocks(gltfJson) {
  const out = [];
  (gltfJson.meshes || []).forEach((m, i) => {
    const b = m && m.extras && m.extras.psdbake;
    if (b && typeof b === 'object' && b.drivers) out.push({ mesh: i, block: b });
  });
  return out;
}

/**
 * The JSON of a .glb (ArrayBuffer or typed array), or of a .gltf's text, parsed: for
 * engines whose loader does not hand the glTF JSON over.
 */
export function glbJson(data) {
  const bytes = data instanceof ArrayBuffer ? new Uint8Array(data) : new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const text = (start, length) => new TextDecoder().decode(bytes.subarray(start, start + length));
  if (bytes.length < 20 || view.getUint32(0, true) !== 0x46546c67) return JSON.parse(text(0, bytes.length));
  const length = view.getUint32(12, true);
  if (view.getUint32(16, true) !== 0x4e4f534a) throw new BlockError('the GLB has no JSON chunk first');
  return JSON.parse(text(20, length));
}
