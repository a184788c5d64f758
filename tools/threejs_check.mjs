// Load a lipanim .glb with three.js's GLTFLoader (in Node, no browser), play its animation
// with an AnimationMixer and compare every vertex at every frame with reference positions.
//
//   npm install three        (in a scratch folder; NODE_PATH or run from there)
//   python -c "import numpy as n; d=n.load('lips.npz'); d['points'].astype('<f4').tofile('p.f32')"
//   node tools/threejs_check.mjs lips.glb p.f32
//
// Prints the largest distance (m); exit code 1 if it exceeds 1e-5 m.
import { readFileSync } from "node:fs";
import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";

const [glbPath, pointsPath] = process.argv.slice(2);
const bytes = readFileSync(glbPath);
const buffer = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
const gltf = await new Promise((resolve, reject) =>
  new GLTFLoader().parse(buffer, "", resolve, reject));
let mesh = null;
gltf.scene.traverse((o) => { if (o.isMesh) mesh = o; });
const reference = new Float32Array(readFileSync(pointsPath).buffer.slice(0));
const base = mesh.geometry.attributes.position;
const targets = mesh.geometry.morphAttributes.position;
const vertices = base.count;
const frames = reference.length / (vertices * 3);
const clip = gltf.animations[0];
const times = clip.tracks[0].times;
const mixer = new THREE.AnimationMixer(gltf.scene);
const action = mixer.clipAction(clip);
action.setLoop(THREE.LoopOnce);
action.clampWhenFinished = true;
action.play();
let worst = 0;
for (let f = 0; f < frames; f++) {
  mixer.setTime(times[f]);
  const w = mesh.morphTargetInfluences;
  for (let v = 0; v < vertices; v++) {
    for (let a = 0; a < 3; a++) {
      let p = base.array[3 * v + a];
      for (let t = 0; t < targets.length; t++) {
        if (w[t] !== 0) p += w[t] * targets[t].array[3 * v + a];  // glTF: relative targets
      }
      worst = Math.max(worst, Math.abs(p - reference[(f * vertices + v) * 3 + a]));
    }
  }
}
console.log(`${glbPath}: ${frames} frames, ${targets.length} morph targets, ` +
            `largest vertex error ${worst.toExponential(3)} m`);
process.exit(worst > 1e-5 ? 1 : 0);
