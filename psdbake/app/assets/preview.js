// psdbake preview: the LBS mesh and the baked mesh of one file, played by three.js.
//
// Both meshes are posed by three itself (GLTFLoader + AnimationMixer): the baked one with
// every weights channel, so its psdbake targets follow the driver curves as in any engine;
// the original one (LBS only) is either the input file given with --original or the baked
// file again with psdbake's targets held at 0. The colour map shows, per vertex, the length
// of the corrective three applies now, |sum_m w_m T_m(v)| over psdbake's targets (bind
// space, model units), relative to the largest corrective any target holds at weight 1.
//
// window.psdbake is the page's test hook (ready, clips, selectClip, seek, play, pause, time,
// positions, weights, magnitudes).
(() => {
  'use strict';
  const DATA = JSON.parse(document.getElementById('psdbake-data').textContent);
  const PALETTE = ['#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b',
    '#e377c2', '#7f7f7f', '#bcbd22', '#17becf']; // matplotlib tab10, as psdbake plot
  const RAMP = [[0.80, 0.82, 0.85], [0.25, 0.55, 0.85], [0.15, 0.75, 0.45],
    [0.95, 0.80, 0.15], [0.85, 0.15, 0.10]]; // grey (no corrective) .. red (largest)
  const $ = (id) => document.getElementById(id);
  const M = DATA.targets.length;
  const state = { clip: -1, time: 0, playing: false, hand: false, layout: 'side', colour: true,
    manual: new Float64Array(M), weights: new Float64Array(M), dirty: true, last: 0 };
  let baked = null;
  let original = null;
  const hooks = { afterUpdate: null, afterPose: null };

  function fail(message) {
    const banner = $('banner');
    banner.hidden = false;
    banner.textContent += (banner.textContent ? '\n' : '') + message;
    console.error(message);
  }

  function bytesOf(id) {
    const text = $(id).textContent.trim();
    if (!text) return null;
    const raw = atob(text);
    const out = new Uint8Array(raw.length);
    for (let i = 0; i < raw.length; i++) out[i] = raw.charCodeAt(i);
    return out.buffer;
  }

  // glTF rotations are unit quaternions; three uses them as stored (see tests/node).
  function normalizeRotations(gltf) {
    gltf.scene.traverse((obj) => obj.quaternion.normalize());
    for (const clip of gltf.animations) {
      for (const track of clip.tracks) {
        if (track.ValueTypeName !== 'quaternion' || track.values.length !== 4 * track.times.length) continue;
        const q = track.values;
        for (let i = 0; i < q.length; i += 4) {
          const n = Math.hypot(q[i], q[i + 1], q[i + 2], q[i + 3]);
          if (n > 0) for (let c = 0; c < 4; c++) q[i + c] /= n;
        }
      }
    }
  }

  async function loadModel(id, role) {
    const gltf = await new THREE.GLTFLoader().parseAsync(bytesOf(id), '');
    normalizeRotations(gltf);
    const found = [];
    gltf.scene.traverse((obj) => {
      const a = gltf.parser.associations.get(obj) || {};
      if (obj.isMesh && a.meshes === DATA.mesh) found.push([a.primitives ?? 0, obj]);
    });
    found.sort((a, b) => a[0] - b[0]);
    const meshes = found.map(([, obj]) => obj);
    if (!meshes.length) throw new Error(`${role}: mesh ${DATA.mesh} not found in the scene`);
    const holder = new THREE.Group();
    holder.add(gltf.scene);
    const clips = DATA.clips.map((c) => gltf.animations.find((a) => a.name === c.name)
      || (role === 'baked' ? gltf.animations[c.animation] : undefined));
    for (const mesh of meshes) {
      if (!mesh.geometry.attributes.normal) mesh.geometry.computeVertexNormals();
      mesh.frustumCulled = false; // skinned bounds are the bind pose's
    }
    return { gltf, holder, meshes, clips, mixer: new THREE.AnimationMixer(gltf.scene) };
  }

  // ------------------------------------------------------------------ posing
  function poseModel(model, zeroBake) {
    model.mixer.stopAllAction(); // restores every bound property to its rest value
    const clip = model.clips[state.clip];
    if (clip) {
      const action = model.mixer.clipAction(clip);
      action.reset();
      action.setLoop(THREE.LoopOnce, 1);
      action.clampWhenFinished = true;
      action.play();
      model.mixer.setTime(state.time);
    }
    if (hooks.afterPose) hooks.afterPose(model); // preview-live.js: joint turns, live drivers
    for (const mesh of model.meshes) {
      const w = mesh.morphTargetInfluences;
      if (!w) continue;
      for (let m = 0; m < M; m++) {
        if (zeroBake) w[DATA.first + m] = 0;
        else if (state.hand) w[DATA.first + m] = state.manual[m];
      }
    }
    model.holder.updateMatrixWorld(true);
  }

  function update() {
    poseModel(baked, false);
    if (original) poseModel(original.model, original.zeroBake);
    const w = baked.meshes[0].morphTargetInfluences;
    for (let m = 0; m < M; m++) state.weights[m] = w ? w[DATA.first + m] : 0;
    colourMap();
    if (hooks.afterUpdate) hooks.afterUpdate();
    state.dirty = true;
  }

  // Scene-space positions (the glTF skinning result, as psdbake pose writes it).
  function positions(model) {
    const v = new THREE.Vector3();
    const offset = model.holder.position;
    model.holder.updateMatrixWorld(true); // a layout change moves the holder before a render
    const out = [];
    for (const mesh of model.meshes) {
      const n = mesh.geometry.attributes.position.count;
      for (let i = 0; i < n; i++) {
        mesh.getVertexPosition(i, v).applyMatrix4(mesh.matrixWorld).sub(offset);
        out.push(v.x, v.y, v.z);
      }
    }
    return out;
  }

  // ------------------------------------------------------------------ colour map
  function correctiveScale() {
    let scale = 0;
    for (const mesh of baked.meshes) {
      const targets = mesh.geometry.morphAttributes.position || [];
      for (let m = 0; m < M; m++) {
        const d = targets[DATA.first + m];
        if (!d) continue;
        for (let i = 0; i < d.count; i++) scale = Math.max(scale, Math.hypot(d.getX(i), d.getY(i), d.getZ(i)));
      }
    }
    return scale;
  }

  function magnitudes(mesh) {
    const n = mesh.geometry.attributes.position.count;
    const sum = new Float64Array(3 * n);
    const targets = mesh.geometry.morphAttributes.position || [];
    for (let m = 0; m < M; m++) {
      const d = targets[DATA.first + m];
      const w = mesh.morphTargetInfluences[DATA.first + m];
      if (!d || w === 0) continue;
      if (!d.isInterleavedBufferAttribute && !d.normalized && d.itemSize === 3) {
        const a = d.array; // the common case, without a call per component
        for (let k = 0; k < 3 * n; k++) sum[k] += w * a[k];
        continue;
      }
      for (let i = 0; i < n; i++) {
        sum[3 * i] += w * d.getX(i);
        sum[3 * i + 1] += w * d.getY(i);
        sum[3 * i + 2] += w * d.getZ(i);
      }
    }
    const out = new Float64Array(n);
    for (let i = 0; i < n; i++) out[i] = Math.hypot(sum[3 * i], sum[3 * i + 1], sum[3 * i + 2]);
    return out;
  }

  function ramp(s) {
    const x = Math.min(Math.max(s, 0), 1) * (RAMP.length - 1);
    const k = Math.min(Math.floor(x), RAMP.length - 2);
    const f = x - k;
    return RAMP[k].map((a, c) => a + f * (RAMP[k + 1][c] - a));
  }

  function colourMap() {
    for (const mesh of baked.meshes) {
      const colours = mesh.geometry.attributes.color;
      const mags = magnitudes(mesh);
      for (let i = 0; i < mags.length; i++) {
        const c = state.colour ? ramp(baked.scale > 0 ? mags[i] / baked.scale : 0) : RAMP[0];
        colours.setXYZ(i, c[0], c[1], c[2]);
      }
      colours.needsUpdate = true;
    }
  }

  function drawRamp() {
    const ctx = $('ramp').getContext('2d');
    for (let x = 0; x < 160; x++) {
      const c = ramp(x / 159).map((v) => Math.round(255 * v));
      ctx.fillStyle = `rgb(${c[0]},${c[1]},${c[2]})`;
      ctx.fillRect(x, 0, 1, 10);
    }
    $('legend-max').textContent = `${baked.scale.toPrecision(3)} model units`;
  }

  // ------------------------------------------------------------------ scene
  const renderer = new THREE.WebGLRenderer({ canvas: $('scene'), antialias: true,
    preserveDrawingBuffer: true });
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xf2f3f5);
  const camera = new THREE.PerspectiveCamera(35, 1, 0.001, 1000);
  const view = { target: new THREE.Vector3(), radius: 1, theta: 0.3, phi: 1.3 };
  scene.add(new THREE.HemisphereLight(0xffffff, 0x8899aa, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  scene.add(sun);

  function placeCamera() {
    const t = view.target;
    camera.position.set(t.x + view.radius * Math.sin(view.phi) * Math.sin(view.theta),
      t.y + view.radius * Math.cos(view.phi), t.z + view.radius * Math.sin(view.phi) * Math.cos(view.theta));
    camera.lookAt(t);
    sun.position.copy(camera.position).add(new THREE.Vector3(0, view.radius, 0));
    state.dirty = true;
  }

  // Side by side: along x for a tall mesh, one above the other for a wide one.
  function frame(bounds) {
    const size = bounds.getSize(new THREE.Vector3());
    const centre = bounds.getCenter(new THREE.Vector3());
    const side = state.layout === 'side' && original;
    const wide = size.x > 1.5 * size.y;
    const gap = side ? (wide ? size.y : size.x) * 1.3 + 0.08 * size.length() : 0;
    const axis = wide ? new THREE.Vector3(0, -1, 0) : new THREE.Vector3(1, 0, 0);
    baked.holder.position.copy(axis).multiplyScalar(gap / 2);
    if (original) original.model.holder.position.copy(axis).multiplyScalar(-gap / 2);
    view.target.copy(centre);
    // fit the motion's extent (plus the gap) in the view, with a 30% margin
    const across = wide ? [size.x, size.y + gap] : [size.x + gap, size.y];
    const half = Math.tan(THREE.MathUtils.degToRad(camera.fov / 2));
    view.radius = 1.3 * (0.5 * Math.max(across[1], across[0] / camera.aspect) / half
      + 0.5 * size.z) + 1e-6;
    camera.near = view.radius / 100;
    camera.far = view.radius * 100;
    camera.updateProjectionMatrix();
    for (const mesh of original ? original.model.meshes : []) mesh.material.wireframe = !side;
    view.labels = [[$('label-original'), side ? original.label : '', original && original.model.holder],
      [$('label-baked'), side ? 'baked (PSD correctives)' : '', baked.holder]];
    view.labelHeight = new THREE.Vector3(centre.x, bounds.max.y + 0.05 * size.length(), centre.z);
    placeCamera();
  }

  // Labels float above each mesh (projected rest-pose top centre).
  function placeLabels() {
    const canvas = renderer.domElement;
    for (const [el, text, holder] of view.labels || []) {
      el.textContent = text;
      if (!text) continue;
      const p = view.labelHeight.clone().add(holder.position).project(camera);
      el.style.left = `${((p.x + 1) / 2) * canvas.clientWidth}px`;
      el.style.top = `${((1 - p.y) / 2) * canvas.clientHeight - 18}px`;
    }
  }

  // Bounds of the baked mesh over every clip (16 times each, at most ~2000 vertices), so
  // the side-by-side layout keeps the two meshes apart through the whole motion.
  function motionBounds() {
    const box = new THREE.Box3();
    const v = new THREE.Vector3();
    const total = baked.meshes.reduce((n, m) => n + m.geometry.attributes.position.count, 0);
    const stride = Math.max(1, Math.floor(total / 2000));
    const saved = [state.clip, state.time];
    const poses = [[-1, 0]];
    DATA.clips.forEach((c, i) => { for (let k = 0; k <= 15; k++) poses.push([i, c.start + (c.end - c.start) * k / 15]); });
    for (const [clip, time] of poses) {
      state.clip = clip;
      state.time = time;
      poseModel(baked, false);
      for (const mesh of baked.meshes) {
        const n = mesh.geometry.attributes.position.count;
        for (let i = 0; i < n; i += stride) box.expandByPoint(mesh.getVertexPosition(i, v).applyMatrix4(mesh.matrixWorld));
      }
    }
    [state.clip, state.time] = saved;
    return box;
  }

  function resize() {
    const canvas = renderer.domElement;
    const w = canvas.clientWidth;
    const h = canvas.clientHeight;
    if (canvas.width !== w || canvas.height !== h) {
      renderer.setSize(w, h, false);
      camera.aspect = w / Math.max(h, 1);
      camera.updateProjectionMatrix();
      state.dirty = true;
    }
    const curves = $('curves');
    if (curves.width !== curves.clientWidth) curves.width = curves.clientWidth;
  }

  function orbit(canvas) {
    let drag = null;
    canvas.addEventListener('pointerdown', (e) => { drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
    canvas.addEventListener('pointerup', () => { drag = null; });
    canvas.addEventListener('pointermove', (e) => {
      if (!drag) return;
      view.theta -= (e.clientX - drag[0]) * 0.01;
      view.phi = Math.min(Math.max(view.phi - (e.clientY - drag[1]) * 0.01, 0.05), 3.09);
      drag = [e.clientX, e.clientY];
      placeCamera();
    });
    canvas.addEventListener('wheel', (e) => {
      e.preventDefault();
      view.radius *= Math.exp(e.deltaY * 0.001);
      placeCamera();
    }, { passive: false });
  }

  window.psdbakePage = { DATA, state, $, PALETTE, update, frame, motionBounds, positions, magnitudes,
    resize, renderer, scene, camera, orbit, placeLabels, correctiveScale, drawRamp, fail, loadModel, hooks,
    models: () => ({ baked, original }),
    setModels: (b, o) => { baked = b; original = o; } };
})();
