// One tile of a wall the server shows (`voltile serve --wall FILE`, docs/wall.md):
// `wall.html?wall=NAME&tile=ID&scene=ID` fills the window with the tile's picture of the scene,
// drawn by the server as a wall rank draws it (the tile's rectangle of the whole wall's virtual
// frame, its stereo mode packed) and handed out through the wall's present barrier, so the
// tiles of a revision appear together. The page asks for the first revision after the one it
// shows (`after=REV`, a long poll) and draws each picture pixel for pixel. While the scene
// changes the server hands out drafts (`x-voltile-refined: false`, one interactive quality for
// the whole wall); for a draft the page asks with `draft=true`, and gets the refined picture once
// the scene is quiet, or the next revision. The status line
// shows only what is wrong (a missing parameter, an unknown wall or tile, a lost server);
// `?status=1` keeps the tile's name and revision in a corner.
//
// Test hook: `voltileTest.tile()` = {wall, tile, width, height, rev, refined, presents, drafts,
// synced, error}.

import { param, withToken } from "./lib/api.js";
import { exposeTestHook } from "./lib/testhook.js";

const canvas = document.getElementById("tile");
const status = document.getElementById("wall-status");
const shown = { wall: param("wall"), tile: param("tile"), width: 0, height: 0, rev: null, refined: null, presents: 0, drafts: 0, synced: null, error: null };
exposeTestHook({ tile: () => ({ ...shown }) });

function say(text, isError) {
  shown.error = isError ? text : null;
  status.textContent = text;
  status.hidden = !text;
  status.classList.toggle("error", !!isError);
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function errorText(r, what) {
  try {
    const j = await r.json();
    if (j && j.error) return j.error;
  } catch (_) { /* not JSON */ }
  return `${what}: HTTP ${r.status}`;
}

async function run() {
  const scene = param("scene");
  const missing = ["wall", "tile", "scene"].filter((k) => !param(k));
  if (missing.length) {
    say(`wall.html needs ?wall=NAME&tile=ID&scene=ID (missing: ${missing.join(", ")})`, true);
    return;
  }
  const enc = encodeURIComponent;
  const r = await fetch(withToken(`/api/walls/${enc(shown.wall)}`));
  if (!r.ok) return say(await errorText(r, `wall ${shown.wall}`), true);
  const wall = await r.json();
  const tile = wall.tiles.find((t) => t.id === shown.tile);
  if (!tile) return say(`wall ${wall.name} has no tile ${shown.tile} (its tiles: ${wall.tiles.map((t) => t.id).join(", ")})`, true);
  // The canvas holds the tile's pixels one for one; CSS fits it to the window.
  canvas.width = shown.width = tile.width;
  canvas.height = shown.height = tile.height;
  const g = canvas.getContext("2d");
  const keep = param("status") === "1";
  const path = `/api/walls/${enc(wall.name)}/tiles/${enc(tile.id)}/frame?scene=${enc(scene)}`;
  let failures = 0;
  for (;;) {
    const after = shown.rev === null ? "" : `&after=${shown.rev}${shown.refined ? "" : "&draft=true"}`;
    let res;
    try {
      res = await fetch(withToken(path + after), { cache: "no-store" });
    } catch (e) {
      failures++;
      say(`the server does not answer (${e.message}); trying again`, true);
      await sleep(Math.min(5000, 250 * 2 ** failures));
      continue;
    }
    if (res.status === 204) continue; // no new revision yet: ask again
    if (!res.ok) {
      failures++;
      say(await errorText(res, `tile ${tile.id}`), true);
      await sleep(Math.min(5000, 250 * 2 ** failures));
      continue;
    }
    failures = 0;
    const bmp = await createImageBitmap(await res.blob());
    g.clearRect(0, 0, canvas.width, canvas.height);
    g.drawImage(bmp, 0, 0);
    bmp.close();
    shown.rev = Number(res.headers.get("x-voltile-rev"));
    shown.refined = res.headers.get("x-voltile-refined") !== "false";
    shown.synced = res.headers.get("x-voltile-synced") === "true";
    shown.presents++;
    if (!shown.refined) shown.drafts++;
    say(keep ? `${wall.name} · ${tile.id} · revision ${shown.rev}${shown.refined ? "" : " · draft"}${shown.synced ? "" : " · alone"}` : "", false);
  }
}

run();
