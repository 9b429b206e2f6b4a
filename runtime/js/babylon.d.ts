// Types of psdbake-runtime/babylon (Babylon.js). No import of Babylon: structural types only.
import type { Driver, SelfTestResult } from './index.js';

interface NodeLike {
  name: string;
  rotationQuaternion: { x: number; y: number; z: number; w: number } | null;
  position: { x: number; y: number; z: number };
  morphTargetManager?: { getTarget(index: number): { influence: number } } | null;
  _internalMetadata?: { gltf?: { pointers?: string[] } };
}

export interface SceneLike {
  transformNodes: NodeLike[];
  meshes: NodeLike[];
  onBeforeRenderObservable: { add(callback: () => void): unknown; remove(observer: unknown): boolean };
}

export interface LiveDrivers {
  drivers: { mesh: number; driver: Driver; objects: NodeLike[] }[];
  update(): void;
  selfTest(tolerance?: number): (SelfTestResult & { mesh: number })[];
  dispose(): void;
}

/** `json`: the glTF JSON the scene was loaded from (Babylon keeps no mesh extras). */
export function attach(scene: SceneLike, json: any, options?: { observe?: boolean }): LiveDrivers;
