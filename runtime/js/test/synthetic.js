// Synthetic blocks shaped as psdbake writes them (format 1), for bench/runtime_js.mjs and the
// allocation test: rotvec controls with random rest rotations, N examples (rest first) at
// random rotations, the default Gaussian kernel and falloff (own radii, rest share), E
// selecting one target per non-rest example (PSD). A and the radii are random.

export function rng(seed) { // mulberry32: the same blocks every run
  let a = seed >>> 0;
  return () => {
    a = (a + 0x6d2b79f5) >>> 0;
    let t = a;
    t = Math.imul(t ^ (t >>> 15), t | 1);
    t ^= t + Math.imul(t ^ (t >>> 7), t | 61);
    return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
  };
}

export function unitQuat(r) {
  const q = [r() - 0.5, r() - 0.5, r() - 0.5, r() - 0.5];
  const n = Math.hypot(...q);
  return q.map((v) => v / n);
}

// moved: each non-rest example moves only this many controls (the others at rest), as
// sculpted examples do; undefined: every control moves (examples from clips)
export function block(n, controls, seed, moved) {
  const r = rng(seed);
  const ctl = [];
  for (let c = 0; c < controls; c++) {
    ctl.push({
      name: `c${c}`, kind: 'rotation', parameterization: 'rotvec', twist_axis: [1, 0, 0], swing_dims: 2,
      scale: 1, columns: [3 * c, 3 * c + 3], node: c, node_name: `n${c}`, target: null, rest_rotation: unitQuat(r),
    });
  }
  const d = 3 * controls;
  const features = [new Array(d).fill(0)];
  for (let k = 1; k < n; k++) {
    const row = Array.from({ length: d }, () => (r() - 0.5) * 2);
    if (moved !== undefined) {
      const keep = new Set(Array.from({ length: moved }, (_, i) => (k * 7 + i * 3) % controls));
      for (let c = 0; c < controls; c++) if (!keep.has(c)) row.fill(0, 3 * c, 3 * c + 3);
    }
    features.push(row);
  }
  const matrix = Array.from({ length: n }, () => Array.from({ length: n }, () => r() - 0.5));
  const radii = ['none', ...Array.from({ length: n - 1 }, () => 0.5 + r())];
  const widths = radii.map((v) => (v === 'none' ? 1 : v));
  const E = Array.from({ length: n }, (_, k) => Array.from({ length: n - 1 }, (_, m) => (m === k - 1 ? 1 : 0)));
  return {
    version: 1, method: 'psd', targets: { first: 0, count: n - 1, names: E[0].map((_, m) => `t${m}`) },
    drivers: {
      controls: ctl, kernel: 'gaussian', sigma: 1.5, degree: -1, ridge: 1e-8, clamp: false, normalize: 'none',
      falloff: { radii, widths, rest_share: [0.35, 0.55], rest_power: 32 },
      examples: features.map((_, k) => `e${k}`), rest_index: 0, features, matrix, powers: [], poly_matrix: [],
      target_weights: E,
    },
  };
}

