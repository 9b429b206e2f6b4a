// Entry of psdbake's vendored three.js bundle: the whole core API plus GLTFLoader (and the
// two example utilities it imports), as one classic script defining the global THREE.
export * from 'three';
export { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
