// Movie panel (button or V): keyframes of the scene, a low-quality preview and the movie itself,
// both rendered by the server as jobs (`POST /api/movies`, docs/movie.md).
//   + keyframe  takes the scene as it is now (camera, lens, transfer function, clip planes,
//               slices, mode, shading, time step) at the next time (2 s after the last one);
//   the list    each keyframe's time (editable), what it shows, "go to" (sends it to the scene
//               as events, so every client of the scene sees it) and remove;
//   preview     the movie at most 480 pixels wide and 12 fps, played in the panel;
//   render      the movie at the chosen size and rate, with the job's progress, then the MP4
//               and its keyframe file (keys.toml, which `voltile movie` renders again) as links.
// The keyframes are kept in the browser per scene (localStorage), so a reload keeps them.
// Store part `movie`: {keys, job} for the test hook.

import { apiJson, withToken } from "../lib/api.js";
import { $ } from "../lib/dom.js";

/** Seconds between a new keyframe and the one before it. */
const GAP_SECONDS = 2;
/** Poll interval of a running job, ms. */
const POLL_MS = 250;

/** A keyframe file's `[[key]]` for a scene state at `time` seconds. */
export function keyOf(st, time) {
  const k = {
    time,
    camera: st.camera,
    lens: st.lens || "none",
    tf: st.tf,
    clip_planes: st.clip_planes,
    cut_face_opacity: st.cut_face_opacity,
    slices: st.slices,
    mode: st.mode.mode,
    shading: st.shading,
  };
  if (st.mode.mode === "isosurface") k.isovalue = st.mode.value;
  if (st.time_steps > 1) k.step = st.t;
  return k;
}

/** What a keyframe shows, in a few words. */
function summary(k, prev) {
  const parts = [];
  const same = (a, b) => JSON.stringify(a) === JSON.stringify(b);
  if (!prev || !same(k.camera, prev.camera)) parts.push("camera");
  if (!prev || !same(k.lens, prev.lens)) parts.push(k.lens === "none" ? "no lens" : "lens");
  if (!prev || !same(k.tf, prev.tf)) parts.push(k.tf && k.tf.name ? `tf ${k.tf.name}` : "tf");
  if (!prev || !same(k.clip_planes, prev.clip_planes)) {
    if (k.clip_planes.length) parts.push(`${k.clip_planes.length} clip`);
  }
  if (!prev || k.mode !== prev.mode) parts.push(k.mode);
  if (k.step != null && (!prev || k.step !== prev.step)) parts.push(`t ${k.step}`);
  return parts.join(" · ") || "same as before";
}

/** The events that show keyframe `k` in the scene. */
function eventsOf(k) {
  const mode = k.mode === "isosurface" ? { mode: "isosurface", value: k.isovalue } : { mode: k.mode };
  const evs = [
    { type: "set-camera", camera: k.camera },
    { type: "set-lens", region: k.lens === "none" ? null : k.lens },
    { type: "set-tf", tf: k.tf },
    { type: "set-clip-planes", planes: k.clip_planes, cut_face_opacity: k.cut_face_opacity },
    { type: "set-slices", slices: k.slices },
    { type: "set-mode", mode },
    { type: "set-shading", enabled: k.shading },
  ];
  if (k.step != null) evs.push({ type: "set-time", t: k.step });
  return evs;
}

/** Returns {togglePanel(show?), addKey()} for the keys. */
export function setupMovie(store, outbox) {
  let keys = [];
  let job = null; // {id, preview, state, progress, ...} of the last job started here
  let polling = null;
  const scene = () => store.get().scene;
  const storageKey = () => `voltile-movie-keys-${store.get().sceneId}`;
  const publish = () => store.set({ movie: { keys: keys.map((k) => ({ ...k })), job } });

  function save() {
    try {
      localStorage.setItem(storageKey(), JSON.stringify(keys));
    } catch (_) { /* storage full or off: the list lives as long as the page */ }
  }

  function load() {
    try {
      const k = JSON.parse(localStorage.getItem(storageKey()) || "[]");
      keys = Array.isArray(k) ? k.filter((x) => x && typeof x.time === "number") : [];
    } catch (_) {
      keys = [];
    }
  }

  function addKey() {
    const st = scene();
    if (!st) return;
    const time = keys.length ? keys[keys.length - 1].time + GAP_SECONDS : 0;
    keys.push(keyOf(st, time));
    changed();
  }

  function changed() {
    save();
    reflect();
    publish();
  }

  /** Times must increase: the first problem, or "". */
  function problem() {
    if (keys.length < 2) return "add at least two keyframes";
    for (let i = 1; i < keys.length; i++) {
      if (!(keys[i].time > keys[i - 1].time)) return `keyframe ${i + 1} is not after keyframe ${i}`;
    }
    return "";
  }

  function reflect() {
    const list = $("movie-keys");
    list.innerHTML = "";
    keys.forEach((k, i) => {
      const li = document.createElement("li");
      const t = document.createElement("input");
      t.type = "number";
      t.min = "0";
      t.step = "0.5";
      t.value = String(k.time);
      t.className = "movie-time";
      t.title = "Time of this keyframe, seconds from the start";
      t.setAttribute("aria-label", `keyframe ${i + 1} time`);
      t.addEventListener("change", () => {
        const v = Number(t.value);
        if (Number.isFinite(v) && v >= 0) keys[i].time = v;
        changed();
      });
      const what = document.createElement("span");
      what.className = "movie-what";
      what.textContent = summary(k, keys[i - 1]);
      const go = document.createElement("button");
      go.textContent = "go to";
      go.title = "Show this keyframe in the scene";
      go.addEventListener("click", () => {
        for (const ev of eventsOf(k)) outbox.send(ev);
      });
      const del = document.createElement("button");
      del.textContent = "×";
      del.title = "Remove this keyframe";
      del.setAttribute("aria-label", `remove keyframe ${i + 1}`);
      del.addEventListener("click", () => {
        keys.splice(i, 1);
        changed();
      });
      li.append(t, document.createTextNode(" s "), what, go, del);
      list.appendChild(li);
    });
    const p = problem();
    const running = job && (job.state === "queued" || job.state === "running");
    $("movie-preview").disabled = !!p || running;
    $("movie-render").disabled = !!p || running;
    $("movie-hint").textContent = p;
    $("movie-button").textContent = keys.length ? `Movie (${keys.length})` : "Movie";
  }

  function showJob() {
    const box = $("movie-job");
    if (!job) {
      box.hidden = true;
      return;
    }
    box.hidden = false;
    const what = job.preview ? "preview" : "movie";
    const pct = Math.round((job.progress || 0) * 100);
    $("movie-progress").value = job.progress || 0;
    $("movie-status").textContent =
      job.state === "failed"
        ? `${what} failed: ${job.error}`
        : job.state === "done"
          ? `${what} done in ${(job.seconds || 0).toFixed(1)} s`
          : `${what}: ${job.phase} ${pct} %`;
    const dl = job.downloads || {};
    const mp4 = dl["movie.mp4"];
    const video = $("movie-video");
    const link = $("movie-download");
    const keysLink = $("movie-keys-file");
    if (job.state === "done" && mp4) {
      const src = withToken(mp4);
      if (video.dataset.src !== src) {
        video.dataset.src = src;
        video.src = src;
      }
      video.hidden = false;
      link.href = src;
      link.download = `${store.get().scene.dataset}-${what}-${job.id}.mp4`;
      link.hidden = false;
      keysLink.href = withToken(dl["keys.toml"]);
      keysLink.download = `${store.get().scene.dataset}-keys-${job.id}.toml`;
      keysLink.hidden = false;
    } else {
      link.hidden = true;
      keysLink.hidden = true;
    }
  }

  async function poll() {
    if (!job) return;
    try {
      const j = await apiJson(job.url);
      job = { ...j, preview: job.preview };
    } catch (e) {
      job = { ...job, state: "failed", error: e.message };
    }
    showJob();
    reflect();
    publish();
    if (job.state === "queued" || job.state === "running") polling = setTimeout(poll, POLL_MS);
  }

  async function start(preview) {
    const st = scene();
    if (!st || problem()) return;
    const [w, h] = $("movie-size").value.split("x").map(Number);
    const body = {
      scene: store.get().sceneId,
      keys,
      width: w,
      height: h,
      fps: Number($("movie-fps").value),
      preview,
    };
    clearTimeout(polling);
    try {
      const j = await apiJson("/api/movies", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify(body),
      });
      job = { ...j, preview };
    } catch (e) {
      job = { id: null, preview, state: "failed", error: e.message, progress: 0 };
    }
    showJob();
    reflect();
    publish();
    if (job.url) poll();
  }

  function togglePanel(show) {
    const p = $("movie-panel");
    p.hidden = show === undefined ? !p.hidden : !show;
    $("movie-button").setAttribute("aria-pressed", String(!p.hidden));
  }

  $("movie-button").addEventListener("click", () => togglePanel());
  $("movie-close").addEventListener("click", () => togglePanel(false));
  $("movie-add").addEventListener("click", addKey);
  $("movie-clear").addEventListener("click", () => {
    keys = [];
    changed();
  });
  $("movie-preview").addEventListener("click", () => start(true));
  $("movie-render").addEventListener("click", () => start(false));

  store.subscribe(["sceneId"], () => {
    load();
    reflect();
    publish();
  });
  reflect();
  publish();
  return { togglePanel, addKey };
}
