// The Voltile viewer page (index.html): wires the features of web/viewer/ to one state store
// (lib/store.js) and one frame source (viewer/frames.js). Each feature subscribes to the store
// parts it needs:
//   scene, rev, change  the scene state from the server, its revision, the event that made it
//   sceneId, info       the scene's id and its dataset's info
//   view                the view frames are asked for (size, wall tile, eye)
//   frame               the header of the frame last drawn on the 3D canvas
//   probe, clip         the probe's result and the clip-plane model (for the overlay)
//   movie               the movie panel's keyframes and its last job
//   error, closedAt     the last error text, when the socket last closed (status line)
// and `window.voltileTest` (lib/testhook.js) gives scripts and the browser tests a few
// read-only views of them.

import { $ } from "./lib/dom.js";
import { Store } from "./lib/store.js";
import { exposeTestHook } from "./lib/testhook.js";
import { setupClip } from "./viewer/clip.js";
import { setupCrop } from "./viewer/crop.js";
import { setupConnection } from "./viewer/connection.js";
import { setupControls } from "./viewer/controls.js";
import { ServerFrameSource } from "./viewer/frames.js";
import { setupInfo } from "./viewer/info.js";
import { setupKeys } from "./viewer/keys.js";
import { setupLegend } from "./viewer/legend.js";
import { setupLens } from "./viewer/lens.js";
import { setupMovie } from "./viewer/movie.js";
import { Outbox } from "./viewer/outbox.js";
import { setupOverlay } from "./viewer/overlay.js";
import { setupPlayback } from "./viewer/playback.js";
import { setupProbe } from "./viewer/probe.js";
import { setupSlices } from "./viewer/slices.js";
import { setupStatus } from "./viewer/status.js";
import { setupView } from "./viewer/view.js";
import { setupView3d } from "./viewer/view3d.js";

const canvas = $("canvas");
const store = new Store({ scene: null, rev: 0, change: null, sceneId: null, info: null, view: null, frame: null, error: null, closedAt: null });
const frames = new ServerFrameSource(store, canvas);
setupView(store, canvas);
const connection = setupConnection(store, frames);
const outbox = new Outbox(connection.send);
// The order below is the order in which features hear of a change (a drawn frame: roam latency,
// playback, slices, overlay, status) and in which pending events are sent (camera, then clip).
const controls = setupControls(store, outbox);
const probe = setupProbe(store, canvas, controls.setIsosurface);
const lens = setupLens(store, outbox);
const playback = setupPlayback(store, outbox);
setupView3d(store, outbox, canvas, probe);
const slices = setupSlices(store, outbox, probe);
const clip = setupClip(store, outbox);
setupCrop(store, outbox);
const movie = setupMovie(store, outbox);
const info = setupInfo(store, outbox);
setupOverlay(store, $("overlay"));
setupLegend(store);
setupStatus(store, connection.connected, lens.roams);
setupKeys(store, outbox, canvas, { lens, clip, probe, controls, playback, movie, info });

// The test hook (documented in web/README.md).
exposeTestHook({
  /** The scene state last received (crates/protocol SceneState JSON), or null. */
  state: () => store.get().scene,
  /** {id, rev}: the scene's id and the newest scene revision received. */
  scene: () => ({ id: store.get().sceneId, rev: store.get().rev }),
  /** {count, header}: frames drawn since the scene was attached, and the last one's header. */
  frame: () => ({ count: frames.count, header: store.get().frame }),
  /** The view declared to the frame source: {width, height, tile?, eye?}. */
  view: () => store.get().view,
  /** Slice panel counters: {loads, requests, maxInFlight, inFlight: {x, y, z}}. */
  slices: () => slices,
  /** {count, last}: probes answered and the last answer (the probe route's JSON). */
  probe: () => ({ count: store.get().probe.count, last: store.get().probe.result }),
  /** {planes: [{on, az, el, offset}], sel}: the clip panel's planes, those off included. */
  clipPlanes: () => ({ planes: store.get().clip.planes, sel: store.get().clip.sel }),
  /** {on, steps, log: [{t, rev, frame_rev, ms}]}: time playback. */
  playback: () => playback.stats,
  /** {scale: {length, unit, px}, axes: [{axis, label, dx, dy}]}: the scale bar and axes marker. */
  marks: () => store.get().marks,
  /** {domain, labels, widgets: [[lo, hi]]}: the colour legend. */
  legend: () => store.get().legend,
  /** {keys, job}: the movie panel's keyframes ([[key]] entries) and its last job's JSON. */
  movie: () => store.get().movie,
  /** Roam latencies: [{ms, first_ms, rev, first_timings, refined_timings, key}]. */
  roams: () => lens.roams,
});
