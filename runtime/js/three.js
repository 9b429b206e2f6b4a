// three.js adapter of psdbake's live drivers. Imports nothing from three.js: it works on
// the objects GLTFLoader returns.
//
//   import { attach } from 'psdbake-runtime/three';
//   const gltf = await new GLTFLoader().loadAsync(url);
//   const live = attach(gltf);               // finds every psdbake mesh of the file
//   // each frame:
//   mixer.update(dt);                        // clips, cross-fades, then IK / procedural
//   live.update();                           // psdbake's morph weights from the live pose
//
// update() reads the local quaternion / position of each control node (and the mesh's own
// morph weights for scalar controls) and writes the weights of psdbake's targets into
// morphTargetInfluences of every primitive of every instance of the mesh, overriding what
// the baked weights channels put there; the other morph targets are left alone. Run it after
// AnimationMixer.update (and after IK), before rendering. Allocation-free per frame.
//
// glTF elements are found through GLTFLoader's parser.associations (object -> {nodes,
// meshes, primitives}); for a clone of gltf.scene (SkeletonUtils.clone), pass
// {root: clone}: objects without associations are then matched by node name (as
// GLTFLoader sanitises it) and mesh primitives by their node.
import { createDriver, findBlocks } from './index.js';

// three's PropertyBinding.sanitizeNodeName: whitespace -> '_', reserved characters removed
function sanitizeNodeName(name) {
  return name.replace(/\s/g, '_').replace(/[[\]./:]/g, '');
}

function indexScene(gltf, root) {
  const associations = gltf.parser && gltf.parser.associations;
  const json = gltf.parser.json;
  const nodes = new Map(); // glTF node index -> Object3D
  const meshes = new Map(); // glTF mesh index -> [Mesh with morphTargetInfluences]
  const byName = new Map();
  root.traverse((obj) => {
    if (obj.name && !byName.has(obj.name)) byName.set(obj.name, obj);
    const a = associations ? associations.get(obj) : undefined;
    if (!a) return;
    if (a.nodes !== undefined && !nodes.has(a.nodes)) nodes.set(a.nodes, obj);
    if (a.meshes !== undefined && obj.morphTargetInfluences) {
      if (!meshes.has(a.meshes)) meshes.set(a.meshes, []);
      meshes.get(a.meshes).push(obj);
    }
  });
  // a clone: no associations; match nodes by name, and meshes through the nodes using them
  (json.nodes || []).forEach((def, i) => {
    if (nodes.has(i) || typeof def.name !== 'string') return;
    const obj = byName.get(sanitizeNodeName(def.name));
    if (!obj) return;
    nodes.set(i, obj);
    if (def.mesh !== undefined && !meshes.has(def.mesh)) {
      const found = [];
      obj.traverse((o) => { if (o.morphTargetInfluences && (o === obj || o.parent === obj)) found.push(o); });
      if (found.length) meshes.set(def.mesh, found);
    }
  });
  return { nodes, meshes };
}

/**
 * Drive psdbake's morph targets of `gltf` (GLTFLoader's result) from the live pose.
 * options.root: the scene to drive (default gltf.scene). Returns {drivers, update(),
 * selfTest(tolerance)}; drivers: [{mesh, driver, objects}] (one per psdbake mesh).
 */
export function attach(gltf, options = {}) {
  const root = options.root || gltf.scene;
  const { nodes, meshes } = indexScene(gltf, root);
  const bindings = [];
  for (const { mesh, block } of findBlocks(gltf.parser.json)) {
    if (block.encoding === 'joints') continue; // helper-joint bakes have no targets
    const driver = createDriver(block);
    const objects = meshes.get(mesh) || [];
    if (!objects.length) throw new Error(`psdbake drivers: mesh ${mesh} is not in the scene`);
    const sources = driver.controls.map((c) => {
      if (c.kind === 2) return objects[0].morphTargetInfluences;
      const obj = nodes.get(c.node);
      if (!obj) throw new Error(`psdbake drivers: control ${c.name}: node ${c.node} (${c.nodeName}) is not in the scene`);
      return c.kind === 0 ? obj.quaternion : obj.position;
    });
    bindings.push({ mesh, driver, objects, sources, first: driver.targets.first });
  }

  function update() {
    for (let b = 0; b < bindings.length; b++) {
      const { driver, sources, objects, first } = bindings[b];
      const inputs = driver.inputs;
      const offsets = driver.inputOffsets;
      const controls = driver.controls;
      for (let i = 0; i < controls.length; i++) {
        const c = controls[i];
        const s = sources[i];
        const o = offsets[i];
        if (c.kind === 0) { inputs[o] = s.x; inputs[o + 1] = s.y; inputs[o + 2] = s.z; inputs[o + 3] = s.w; }
        else if (c.kind === 1) { inputs[o] = s.x; inputs[o + 1] = s.y; inputs[o + 2] = s.z; }
        else inputs[o] = s[c.target];
      }
      const w = driver.update();
      for (let j = 0; j < objects.length; j++) {
        const influences = objects[j].morphTargetInfluences;
        for (let m = 0; m < w.length; m++) influences[first + m] = w[m];
      }
    }
  }

  function selfTest(tolerance = 1e-9) {
    return bindings.map(({ mesh, driver }) => ({ mesh, ...driver.selfTest(tolerance) }));
  }

  return { drivers: bindings.map(({ mesh, driver, objects }) => ({ mesh, driver, objects })), update, selfTest };
}
