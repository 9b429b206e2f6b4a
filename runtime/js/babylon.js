// Babylon.js adapter of psdbake's live drivers. Imports nothing from Babylon.js: it works on
// the scene the glTF loader filled.
//
// Babylon's glTF loader keeps extras as metadata on nodes, cameras, materials and
// animations, not on meshes, so the adapter does not look for the block on the scene: it
// takes the glTF JSON itself, either from the loader or read from the file:
//
//   import { attach } from 'psdbake-runtime/babylon';
//   import { glbJson } from 'psdbake-runtime';
//   let json;
//   const container = await LoadAssetContainerAsync(url, scene, {
//     pluginOptions: { gltf: { onParsed: (data) => { json = data.json; } } },
//   });                                        // or: json = glbJson(await (await fetch(url)).arrayBuffer())
//   container.addAllToScene();
//   const live = attach(scene, json);          // updates from scene.onBeforeRenderObservable
//
// glTF elements are matched through the loader's pointer metadata
// (`_internalMetadata.gltf.pointers`: "/nodes/3" on a node's TransformNode,
// "/meshes/0/primitives/1" on a primitive's Mesh), else by node name. update() runs in
// onBeforeRenderObservable, which Scene.render notifies after animate(): it reads each
// control node's rotationQuaternion / position (and the mesh's own morph influences for
// scalar controls) and sets the influence of psdbake's targets on the MorphTargetManager
// of every primitive of the mesh, overriding the baked weights animation; other targets
// are left alone. Pass {observe: false} to call update() yourself (after IK, for example).
import { createDriver, findBlocks } from './index.js';

function pointersOf(obj) {
  const meta = obj._internalMetadata;
  return (meta && meta.gltf && meta.gltf.pointers) || [];
}

function indexScene(scene, json) {
  const nodes = new Map(); // glTF node index -> TransformNode
  const meshes = new Map(); // glTF mesh index -> [Mesh with a morphTargetManager]
  const all = [...scene.transformNodes, ...scene.meshes];
  for (const obj of all) {
    for (const p of pointersOf(obj)) {
      let m = /^\/nodes\/(\d+)$/.exec(p);
      // a skinned mesh carries its node's pointer too, untransformed: prefer the node's
      // own TransformNode (the one with the glTF TRS)
      if (m && (!nodes.has(Number(m[1])) || !nodes.get(Number(m[1])).rotationQuaternion)) nodes.set(Number(m[1]), obj);
      m = /^\/meshes\/(\d+)\/primitives\/\d+$/.exec(p);
      if (m && obj.morphTargetManager) {
        const i = Number(m[1]);
        if (!meshes.has(i)) meshes.set(i, []);
        if (!meshes.get(i).includes(obj)) meshes.get(i).push(obj);
      }
    }
  }
  (json.nodes || []).forEach((def, i) => {
    if (nodes.has(i)) return;
    const name = def.name || `node${i}`;
    const obj = all.find((o) => o.name === name);
    if (obj) nodes.set(i, obj);
  });
  return { nodes, meshes };
}

/**
 * Drive psdbake's morph targets in `scene` from the live pose. `json`: the glTF JSON the
 * scene was loaded from. options.observe (default true): update from
 * scene.onBeforeRenderObservable. Returns {drivers, update(), selfTest(tolerance),
 * dispose()}.
 */
export function attach(scene, json, options = {}) {
  const { nodes, meshes } = indexScene(scene, json);
  const bindings = [];
  for (const { mesh, block } of findBlocks(json)) {
    if (block.encoding === 'joints') continue;
    const driver = createDriver(block);
    const objects = meshes.get(mesh) || [];
    if (!objects.length) throw new Error(`psdbake drivers: mesh ${mesh} is not in the scene`);
    const first = driver.targets.first;
    // per primitive, psdbake's MorphTargets in target order
    const targets = objects.map((o) => {
      const manager = o.morphTargetManager;
      const list = [];
      for (let m = 0; m < driver.weights.length; m++) list.push(manager.getTarget(first + m));
      return list;
    });
    const sources = driver.controls.map((c) => {
      if (c.kind === 2) return objects[0].morphTargetManager;
      const obj = nodes.get(c.node);
      if (!obj) throw new Error(`psdbake drivers: control ${c.name}: node ${c.node} (${c.nodeName}) is not in the scene`);
      return obj;
    });
    bindings.push({ mesh, driver, objects, targets, sources });
  }

  function update() {
    for (let b = 0; b < bindings.length; b++) {
      const { driver, sources, targets } = bindings[b];
      const inputs = driver.inputs;
      const offsets = driver.inputOffsets;
      const controls = driver.controls;
      for (let i = 0; i < controls.length; i++) {
        const c = controls[i];
        const s = sources[i];
        const o = offsets[i];
        if (c.kind === 0) {
          const q = s.rotationQuaternion; // read each frame: animations may replace it
          if (q) { inputs[o] = q.x; inputs[o + 1] = q.y; inputs[o + 2] = q.z; inputs[o + 3] = q.w; }
          else { inputs.set(c.rest, o); } // no quaternion: a node never rotated
        } else if (c.kind === 1) {
          const p = s.position;
          inputs[o] = p.x; inputs[o + 1] = p.y; inputs[o + 2] = p.z;
        } else inputs[o] = s.getTarget(c.target).influence;
      }
      const w = driver.update();
      for (let j = 0; j < targets.length; j++) {
        const list = targets[j];
        for (let m = 0; m < w.length; m++) list[m].influence = w[m];
      }
    }
  }

  const observer = options.observe === false ? null : scene.onBeforeRenderObservable.add(update);
  return {
    drivers: bindings.map(({ mesh, driver, objects }) => ({ mesh, driver, objects })),
    update,
    selfTest: (tolerance = 1e-9) => bindings.map(({ mesh, driver }) => ({ mesh, ...driver.selfTest(tolerance) })),
    dispose() { if (observer) scene.onBeforeRenderObservable.remove(observer); },
  };
}
