# lipanim 0.1.0 synthetic capture session (lipanim synth).
# Every setting used; regenerate with: lipanim synth --config session.yaml --out DIR
# model: data/models/template.ply (53349 vertices)

track:  # Marker tracking in video (`lipanim track`, SPEC §1 step 1).
  marker_colour: green  # colour of the stickers (the centre of the hue range)
  hue_tolerance: 35.0  # half-width of the sticker hue range (degrees of 360)
  min_saturation: 0.4  # least HSV saturation of a sticker pixel (0 … 1)
  min_value: 0.15  # least HSV value (brightness) of a sticker pixel (0 … 1)
  min_area: 6.0  # smallest sticker blob (px², full resolution)
  max_area: 5000.0  # largest sticker blob (px², full resolution)
  start_frames: 150  # frames searched from the start for one showing all 16 markers (to label them)
  gate: 0.25  # largest distance of a refined marker from its (aligned) prediction, as a fraction of the median nearest-marker distance at labelling
  reacquire_gate: 0.4  # the same for a lost marker coming back (predicted from the others)
  min_area_ratio: 0.5  # a marker showing less than this fraction of its usual area (partly hidden) is reported lost
  stride: 0  # blob detection on every n-th pixel (centres are then refined at full resolution); 0 = 2 for stickers of radius >= 3.5 px, else 1
  smooth: 0  # centred Savitzky-Golay smoothing window (frames, degree 2; no lag); 0 = off

interp:  # Homotopy interpolation between keyframes (SPEC §3).
  fps: 30.0  # output frame rate of interpolated motion (frames/s)
  blend_n: 0.0  # blending parameter n > -1: R(1/2) = (1+n)/(2+n); larger n favours the later key
  mode: paper  # paper: per-marker cylindrical frame (= Cartesian); ring: polar about the mouth axis
  velocity: auto  # key velocities: auto (given if the keys have them, else central), given, backward, central, dense
  dense_half_window: 0.1  # dense velocities: half-width of the local polynomial fit (s)
  dense_order: 2  # dense velocities: degree of the local polynomial

muscle:  # Orbicularis-oris wireframe (SPEC §4).
  ring: linear  # points between markers: linear (the paper) or spline (closed periodic cubic)

model:  # Face models (SPEC §5).
  path: ''  # face mesh (.ply/.obj/.glb) used when --model is not given; empty: the bundled template (data/models/template.ply)
  units: ''  # unit of the model's coordinates when --model-units is not given; empty: the sidecar's units, else m

deform:  # Face mesh deformation by the markers (SPEC §5).
  radius: 0.03  # geodesic distance (m) from the outer lip contour beyond which nothing moves; the falloff to 0 starts at half of it
  weights: harmonic  # harmonic (bounded, never overshoots) or biharmonic (smoother, can overshoot near close markers)
  follow_rings: true  # surface paths between neighbouring markers follow the muscle ring (muscle.ring); false: only the 16 marker vertices are constrained

animate:  # `lipanim animate`: keyframes, output rate, camera (SPEC §1 steps 2–6).
  fps: 30.0  # output frame rate of the point caches (frames/s)
  key_rate: 8.0  # keyframes per second sampled from tracks (the paper's 8)
  fov_deg: 40.0  # horizontal field of view (degrees) assumed when no --camera is given
  depth: prior  # depth of lifted markers: prior (a linear lip-motion model fitted to each frame) or camera (each marker keeps its rest depth)
  prior_noise: 0.0005  # depth prior: tracking noise at the face (m) against the model's spread

stream:  # Live mode (`lipanim stream`, SPEC §7); keys/s and frames/s: animate's key_rate, fps.
  host: 127.0.0.1  # address the receiver binds and the sender connects to
  port: 7460  # TCP port (the receiver takes any free one for 0)
  slack: 0.05  # receiver: waiting for a key beyond one key interval before extrapolating (s, >= 0)
  max_extrapolation: 0.25  # receiver: longest a marker is extrapolated with its last velocity before it is held (s, >= 0)
  hello_timeout: 5.0  # receiver: a connection that sends no hello within this is closed (s)
  idle_timeout: 10.0  # receiver: a connection that sends nothing it can take for this long is closed (s)
  max_seconds: 300.0  # receiver: longest session; then it is ended and written (s; writing USD holds every frame: 190 MB per 10 s on the 53k-vertex template)
  token: ''  # shared secret: the receiver refuses a hello without it (empty: none)

render:  # Preview rendering (`lipanim render`): offscreen GL, H.264 MP4.
  width: 640  # width of each panel (px, even)
  height: 480  # height of each panel (px, even)
  fps: 0.0  # output frame rate (frames/s); 0 = the animation's own
  msaa: 4  # multisample anti-aliasing samples per pixel (0 = off)
  view: mouth  # what the camera frames: mouth (the markers, else the face) or face
  margin: 1.6  # framed region's width and height as a multiple of its points' extent
  fov_deg: 20.0  # vertical field of view of the camera (degrees)
  skin: '#deab8f'  # colour of the face mesh (sRGB hex)
  background: '#26262b'  # background colour (sRGB hex)
  light: 3.0  # key light intensity (from above the camera)
  ambient: 0.35  # ambient light intensity (>= 0)
  crf: 18  # H.264 quality: 0 lossless … 51 worst (libx264 crf)
  preset: medium  # libx264 speed preset (slower = smaller file)

synth:  # Synthetic helmet-camera sessions with ground truth (`lipanim synth`, SPEC §8).
  duration: 10.0  # length of the session (s)
  seed: 0  # random seed (>= 0): the same seed gives the same session
  fps: 30.0  # video frame rate (frames/s)
  width: 640  # image width (px, even)
  height: 480  # image height (px, even)
  rate: 5.0  # speaking rate (syllables/s)
  fast: false  # fast speech: the speaking rate times 1.8
  extreme: false  # extreme mouth shapes mixed in: shout, hard pucker, wide grin, lips rolled in
  fov_deg: 45.0  # horizontal field of view of the camera (degrees)
  distance: 0.12  # camera distance from the mouth centre (m)
  elevation_deg: 5.0  # camera direction above (+) or below (-) the face's forward axis (degrees)
  azimuth_deg: 0.0  # camera direction towards the mouth's right corner outer_4 (+) or left (degrees)
  marker_color: '#10e030'  # colour of the marker stickers (sRGB hex)
  marker_radius: 0.0015  # radius of the round marker stickers (m)
  skin: '#deab8f'  # colour of the face (sRGB hex)
  background: '#202024'  # background colour (sRGB hex)
  light: 3.0  # key light intensity (from above the camera)
  ambient: 0.35  # ambient light intensity (>= 0)
  msaa: 4  # multisample anti-aliasing samples per pixel (0 = off)
  noise: false  # add Gaussian sensor noise (noise_sigma)
  noise_sigma: 4.0  # sensor noise standard deviation (grey levels of 255)
  blur: false  # motion blur: average blur_samples renders over the shutter
  blur_shutter: 0.5  # exposure time as a fraction of the frame interval, centred on the frame time
  blur_samples: 5  # renders averaged per blurred frame (odd)
  flicker: false  # lighting flicker: brightness varies by flicker_amount
  flicker_amount: 0.08  # largest relative brightness change of flicker
  occlusion: false  # occluders (a finger, a microphone) cross the mouth now and then
  occluders: 3  # number of occlusion events in the session
  crf: 12  # H.264 quality: 0 lossless … 51 worst (libx264 crf)
  preset: medium  # libx264 speed preset (slower = smaller file)
