// Types of psdbake-runtime (index.js). The block format: docs/drivers-format.md.

/** Block versions this runtime reads. */
export const SUPPORTED_VERSIONS: readonly number[];

/** Thrown by parseBlock / createDriver for a block this runtime cannot read. */
export class BlockError extends Error {}

export type ControlKind = 0 | 1 | 2; // rotation | translation | scalar

export interface ParsedControl {
  name: string;
  kind: ControlKind;
  kindName: 'rotation' | 'translation' | 'scalar';
  /** rotation: 0 rotvec, 1 swing_twist, 2 swing, 3 twist, 4 quaternion; else -1 */
  param: number;
  swingDims: 2 | 3;
  scale: number;
  /** first feature column and number of columns */
  column: number;
  dims: number;
  axis: [number, number, number];
  e1: number[];
  e2: number[];
  /** glTF node index (rotation / translation controls) */
  node: number | null;
  nodeName: string | null;
  /** morph target index (scalar controls) */
  target: number | null;
  /** rest rotation (4), rest translation (3) or rest morph weight (1) */
  rest: Float64Array;
}

export interface TestVector {
  name: string;
  /** packed local inputs, as Driver.inputs */
  inputs: Float64Array;
  cardinal: Float64Array;
  weights: Float64Array;
}

/** The normalised block (what parseBlock returns). Matrices are row-major. */
export interface ParsedBlock {
  version: number;
  method: string;
  encoding: string;
  targets: { first: number; count: number; names: string[] };
  controls: ParsedControl[];
  /** examples, feature dims, polynomial terms, targets */
  N: number;
  D: number;
  R: number;
  M: number;
  kernel: number;
  kernelName: string;
  sigma: number;
  clamp: boolean;
  normalize: number;
  features: Float64Array; // N x D
  matrix: Float64Array; // N x N (A)
  powers: Int32Array; // R x D
  polyMatrix: Float64Array; // R x N (B)
  targetWeights: Float64Array; // N x M (E)
  falloff: null | { radii: Float64Array; widths: Float64Array; restShare: Float64Array | null; restMetric: Float64Array | null };
  examples: string[];
  restIndex: number | null;
  testVectors: TestVector[];
}

/** A `mesh.extras.psdbake` block as JSON.parse gives it. */
export type PsdbakeBlock = { version: number; drivers: Record<string, unknown>; [key: string]: unknown };

export interface SelfTestResult {
  ok: boolean;
  count: number;
  maxError: number;
  failures: { name: string; maxError: number }[];
}

export function parseBlock(block: PsdbakeBlock): ParsedBlock;

export class Driver {
  constructor(block: PsdbakeBlock);
  readonly spec: ParsedBlock;
  readonly controls: ParsedControl[];
  readonly targets: { first: number; count: number; names: string[] };
  readonly testVectors: TestVector[];
  /** offset of each control's values in `inputs` */
  readonly inputOffsets: Int32Array;
  /**
   * Packed local pose values, in control order: rotation control -> its node's local
   * rotation x, y, z, w; translation -> local translation x, y, z; scalar -> the morph
   * weight of its target. Not rest-relative: the driver subtracts the rest itself.
   */
  readonly inputs: Float64Array;
  readonly restInputs: Float64Array;
  /** scaled pose features (D) of the last update */
  readonly features: Float64Array;
  /** pose-space distances (N) of the last update */
  readonly distances: Float64Array;
  /** example (cardinal) weights (N) of the last update */
  readonly cardinal: Float64Array;
  /** psdbake's target weights (M) of the last update */
  readonly weights: Float64Array;
  setRest(): void;
  /** Steps 1-3 per control: out[c * N + k] the squared distance on control c to example k. */
  controlSqDistances(out: Float64Array): Float64Array;
  /** Evaluate at `inputs`; returns `weights`. Allocation-free. */
  update(): Float64Array;
  selfTest(tolerance?: number): SelfTestResult;
}

export function createDriver(block: PsdbakeBlock): Driver;
export function evaluate(driver: Driver, inputs: ArrayLike<number>, out?: Float64Array): Float64Array;
export function selfTest(driverOrBlock: Driver | PsdbakeBlock, tolerance?: number): SelfTestResult;
export function findBlocks(gltfJson: { meshes?: { extras?: { psdbake?: PsdbakeBlock } }[] }): { mesh: number; block: PsdbakeBlock }[];
/** The JSON of a .glb (or a .gltf's text), parsed. */
export function glbJson(data: ArrayBuffer | ArrayBufferView): any;

/** `extras.psdbake.gpu` versions this runtime reads. */
export const SUPPORTED_GPU_VERSIONS: readonly number[];

/** output.live: gpu: the per-frame U x N row table of exact WPSD (docs/drivers-format.md). */
export class WpsdRows {
  /** `rows`: the gpu `rows` accessor's floats (U * L pairs of float32 part and rest). */
  constructor(driver: Driver, block: PsdbakeBlock, rows: Float32Array);
  readonly driver: Driver;
  readonly U: number;
  readonly N: number;
  readonly C: number;
  /** the example not stored per vertex (the rest one, zero corrective) or -1; K stored */
  readonly rest: number;
  readonly K: number;
  readonly bound: boolean;
  /** (between_factor, between_share) of the bound's looser limit between the examples,
   * or null (the plain limit b_i) */
  readonly between: Float64Array | null;
  /** (length_factor, length_floor): deep between the examples the limit also follows the
   * interpolant of their posed lengths (the lengths accessor), or null (it does not) */
  readonly lengths: Float64Array | null;
  /** c (U x N, row-major) of the last update */
  readonly table: Float64Array;
  /** per row the bound limit's multiple 1 + (F - 1) n_u of the last update (1 without
   * `between`) */
  readonly limitScale: Float64Array;
  /** per row the between share n_u of the last update (0 without `between`) */
  readonly share: Float64Array;
  /** the texture's data: `table` as float32, then (with `between`) `limitScale`, then
   * (with `lengths`) `share` */
  readonly table32: Float32Array;
  /** The table at the driver's current `inputs`. Allocation-free. */
  update(): Float64Array;
}

/** Exact WPSD correctives (V x 3) on the CPU: `vertex` (V x 2) and `positions` (V K x 3)
 * the gpu accessors' floats, `linear` (V x 9, row-major) each vertex's LBS linear part for
 * the bound (omitted: no bound), `lengths` (V K) the gpu lengths accessor's floats (needed
 * with `rows.lengths` and `linear`). */
export function wpsdDeltas(rows: WpsdRows, vertex: Float32Array, positions: Float32Array, out: Float64Array, linear?: Float64Array, lengths?: Float32Array): Float64Array;
