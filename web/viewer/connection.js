// The viewer's scene: the dataset list, opening or joining the page's scene (`?scene=`,
// `?dataset=`, "New scene"), the scene WebSocket, and the dataset's info. Store parts it sets:
// `sceneId`, `scene` (the scene state, with `rev` its revision and `change` = {cause, mine}: the
// event that made it and whether this page sent it), `info` (the scene dataset's
// /api/datasets/{name}) and `error`.

import { apiJson, createScene, openScene, pageLink, param, rememberScene, sceneLinks } from "../lib/api.js";
import { $ } from "../lib/dom.js";
import { SceneSocket } from "../lib/socket.js";

/** Connects the page to its scene; returns {send(event), connected()}. `frames` is the
 * ServerFrameSource that receives the socket's frames. */
export function setupConnection(store, frames) {
  let socket = null;
  let infoLoading = null;

  function attach(id) {
    socket?.close();
    store.set({ sceneId: id });
    $("scene-id").textContent = "scene " + id;
    const links = sceneLinks(id);
    $("share").href = links.join;
    $("share-copy").href = links.copy;
    $("open-tf").href = pageLink("tf.html");
    const s = new SceneSocket(id, {
      onState: (scene, msg) => store.set({ scene, rev: msg.rev, change: { cause: msg.cause ?? null, mine: s.mine(msg) } }),
      onFrame: (header, bytes) => frames.receive(header, bytes),
      onError: (m) => store.set({ error: m }),
      onClose: () => store.set({ closedAt: performance.now() }),
    });
    socket = s;
    frames.connect(s);
  }

  // The scene dataset's info (dimensions, spacing, value range), fetched when it changes.
  store.subscribe(["scene"], async ({ scene, info }) => {
    if ((info && info.name === scene.dataset) || infoLoading === scene.dataset) return;
    infoLoading = scene.dataset;
    try {
      const next = await apiJson(`/api/datasets/${encodeURIComponent(scene.dataset)}`);
      if (next.name === store.get().scene.dataset) store.set({ info: next });
    } catch (e) {
      store.set({ error: e.message });
    } finally {
      infoLoading = null;
    }
  });

  /** A notice about the scene the link opened (a copy, a stale link), until dismissed. */
  function showNotice(text) {
    $("notice").hidden = !text;
    $("notice-text").textContent = text || "";
  }
  $("notice-close").addEventListener("click", () => showNotice(null));

  $("new-scene").addEventListener("click", async () => {
    try {
      const id = await createScene($("dataset").value || null);
      rememberScene(id);
      showNotice(null);
      attach(id);
    } catch (e) {
      store.set({ error: e.message });
    }
  });

  (async () => {
    try {
      const list = await apiJson("/api/datasets");
      const sel = $("dataset");
      sel.innerHTML = "";
      for (const d of list) {
        const o = document.createElement("option");
        o.value = d.name;
        o.textContent = `${d.name} (${d.dims.x}×${d.dims.y}×${d.dims.z} ${d.voxel_type}${d.time_steps > 1 ? ", " + d.time_steps + " steps" : ""})`;
        sel.appendChild(o);
      }
      if (param("dataset")) sel.value = param("dataset");
      const { id, notice } = await openScene();
      showNotice(notice);
      attach(id);
    } catch (e) {
      store.set({ error: e.message });
    }
  })();

  return {
    send: (ev) => socket?.send(ev),
    connected: () => !!socket && socket.open,
  };
}
