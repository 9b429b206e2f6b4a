// Types of psdbake-runtime/three (three.js). No import of three: structural types only.
import type { Driver, SelfTestResult } from './index.js';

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
