// Types of psdbake-runtime/three (three.js). No import of three: structural types only.
import type { Driver, SelfTestResult, WpsdRows } from './index.js';

interface Object3DLike {
  name: string;
  parent: Object3DLike | null;
  quaternion: { x: number; y: number; z: number; w: number };
  position: { x: number; y: number; z: number };
  morphTargetInfluences?: number[];
  traverse(callback: (object: Object3DLike) => void): void;
}

/** What GLTFLoader resolves to (only the parts the adapter reads). */
export interface GLTFLike {
  scene: Object3DLike;
  parser: { json: any; associations: Map<unknown, { nodes?: number; meshes?: number; primitives?: number }> };
}

export interface LiveDrivers {
  drivers: { mesh: number; driver: Driver; objects: Object3DLike[] }[];
  /** Run after AnimationMixer.update (and IK), before rendering. Allocation-free. */
  update(): void;
  selfTest(tolerance?: number): (SelfTestResult & { mesh: number })[];
}

export function attach(gltf: GLTFLike, options?: { root?: Object3DLike }): LiveDrivers;

/** Texels per row of psdbake's data textures. */
export const TEXTURE_WIDTH: number;

export interface LiveGpu {
  bindings: { mesh: number; driver: Driver; rows: WpsdRows; objects: Object3DLike[] }[];
  /** Run after AnimationMixer.update (and IK), before rendering: the row table uploaded,
   * psdbake's baked targets set to 0. */
  update(): void;
  dispose(): void;
}

/** Exact live WPSD (output.live: gpu) in the vertex stage of each psdbake primitive's
 * material (a patched clone). `THREE`: the three.js module. */
export function attachGpu(gltf: GLTFLike, THREE: any, options?: { root?: Object3DLike }): Promise<LiveGpu>;

/** The onBeforeCompile patch attachGpu applies (for other materials of a primitive:
 * `object.userData.psdbakeGpu` holds its uniforms and defines). */
export function patchMaterial<M>(material: M, uniforms: Record<string, { value: unknown }>, defines: Record<string, number>): M;
