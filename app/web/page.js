// probeless export-web: one catalogue piece lit by the exported light (window.PROBELESS, written by
// app/web/page.py) in three.js (window.THREE). Diffuse light: the LightProbe (the engines' SH,
// three.js axes); background: the non-negative environment map (equirectangular, three.js's
// equirectUv layout); the dominant light casts the piece's shadow onto a ShadowMaterial floor
// (a DirectionalLight of intensity 0: its shadow map only, its light is already in the probe).
// Drag to orbit. document.title becomes "rendered" after the first frame.
(function () {
  'use strict';
  const THREE = window.THREE;
  const D = window.PROBELESS;
  if (location.hash === '#bare') document.body.classList.add('bare');

  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  renderer.setSize(window.innerWidth, window.innerHeight);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  renderer.toneMapping = THREE.NoToneMapping;
  renderer.shadowMap.enabled = true;
  renderer.shadowMap.type = THREE.PCFShadowMap;
  document.body.appendChild(renderer.domElement);

  const scene = new THREE.Scene();

  // environment map: RGBA half floats, first row = the nadir (DataTexture rows run from v = 0)
  const raw = atob(D.env.half_rgba_base64);
  const bytes = new Uint8Array(raw.length);
  for (let i = 0; i < raw.length; i++) bytes[i] = raw.charCodeAt(i);
  const env = new THREE.DataTexture(new Uint16Array(bytes.buffer), D.env.width, D.env.height,
    THREE.RGBAFormat, THREE.HalfFloatType);
  env.mapping = THREE.EquirectangularReflectionMapping;
  env.colorSpace = THREE.LinearSRGBColorSpace;
  env.magFilter = THREE.LinearFilter;
  env.minFilter = THREE.LinearFilter;
  env.needsUpdate = true;
  scene.background = env;

  const probe = new THREE.LightProbe();
  probe.sh.fromArray(D.sh9.flat());
  probe.intensity = 1.0;
  scene.add(probe);

  const geo = new THREE.BufferGeometry();
  geo.setAttribute('position', new THREE.Float32BufferAttribute(D.piece.positions, 3));
  geo.setAttribute('normal', new THREE.Float32BufferAttribute(D.piece.normals, 3));
  geo.setIndex(D.piece.indices);
  const a = D.piece.albedo;
  const mat = new THREE.MeshLambertMaterial({
    color: new THREE.Color().setRGB(a[0], a[1], a[2], THREE.LinearSRGBColorSpace),
  });
  // the project's highlight from the dominant light (app/render/reference.py composite_virtual):
  // ks * specular_scale * E * (s + 8) / (8 pi) * max(0, n.h)^s * max(0, n.l), added to three.js's
  // Lambert result (the DirectionalLight has intensity 0, so three.js adds none of its own)
  const spec = D.piece.specular;
  mat.onBeforeCompile = (shader) => {
    shader.uniforms.pSpecular = { value: new THREE.Vector3().fromArray(spec.colour).multiplyScalar(spec.scale) };
    shader.uniforms.pShininess = { value: spec.shininess };
    shader.uniforms.pLightDir = { value: new THREE.Vector3().fromArray(D.dominant.direction) };
    shader.uniforms.pLightColour = { value: new THREE.Vector3().fromArray(D.dominant.color) };
    shader.fragmentShader = shader.fragmentShader
      .replace('#include <common>', '#include <common>\nuniform vec3 pSpecular, pLightDir, pLightColour;\nuniform float pShininess;')
      .replace('#include <opaque_fragment>', [
        'vec3 pL = normalize((viewMatrix * vec4(pLightDir, 0.0)).xyz);',
        'vec3 pH = normalize(pL + normalize(vViewPosition));',
        'float pNL = max(dot(normal, pL), 0.0);',
        'float pNH = max(dot(normal, pH), 0.0);',
        'outgoingLight += pSpecular * pLightColour * ((pShininess + 8.0) / (8.0 * PI)) * pow(pNH, pShininess) * pNL;',
        '#include <opaque_fragment>'].join('\n'));
  };
  const piece = new THREE.Mesh(geo, mat);
  piece.castShadow = true;
  scene.add(piece);

  const target = new THREE.Vector3().fromArray(D.camera.target);
  const sun = new THREE.DirectionalLight(0xffffff, 0.0);
  sun.position.copy(target).addScaledVector(new THREE.Vector3().fromArray(D.dominant.direction), 4.0);
  sun.target.position.copy(target);
  sun.castShadow = D.dominant.shadow_opacity > 0;
  sun.shadow.mapSize.set(2048, 2048);
  const r = D.piece.radius * 2.5;
  Object.assign(sun.shadow.camera, { left: -r, right: r, top: r, bottom: -r, near: 0.1, far: 10 });
  sun.shadow.camera.updateProjectionMatrix();
  sun.shadow.bias = -0.0005;
  scene.add(sun, sun.target);

  const floor = new THREE.Mesh(new THREE.PlaneGeometry(r * 4, r * 4),
    new THREE.ShadowMaterial({ opacity: D.dominant.shadow_opacity }));
  floor.rotation.x = -Math.PI / 2;
  floor.receiveShadow = true;
  scene.add(floor);

  const camera = new THREE.PerspectiveCamera(D.camera.fov_y_deg, window.innerWidth / window.innerHeight,
    0.02, 50);
  camera.position.fromArray(D.camera.position);
  camera.lookAt(target);

  document.getElementById('caption').textContent =
    `${D.piece.name} lit by ${D.source.split('/').slice(-2).join('/')} ` +
    `(three.js ${THREE.REVISION}: LightProbe + environment map; drag to orbit)`;

  function draw() { renderer.render(scene, camera); }
  draw();
  document.title = 'rendered';

  let drag = null;
  const offset = new THREE.Vector3();
  renderer.domElement.addEventListener('pointerdown', (e) => { drag = [e.clientX, e.clientY]; });
  window.addEventListener('pointerup', () => { drag = null; });
  window.addEventListener('pointermove', (e) => {
    if (!drag) return;
    const s = new THREE.Spherical().setFromVector3(offset.copy(camera.position).sub(target));
    s.theta -= (e.clientX - drag[0]) * 0.01;
    s.phi = Math.min(Math.max(s.phi - (e.clientY - drag[1]) * 0.01, 0.05), Math.PI / 2 - 0.02);
    drag = [e.clientX, e.clientY];
    camera.position.copy(target).add(offset.setFromSpherical(s));
    camera.lookAt(target);
    draw();
  });
  window.addEventListener('resize', () => {
    renderer.setSize(window.innerWidth, window.innerHeight);
    camera.aspect = window.innerWidth / window.innerHeight;
    camera.updateProjectionMatrix();
    draw();
  });
})();
