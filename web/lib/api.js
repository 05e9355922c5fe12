// The page URL and the HTTP API, shared by both pages: the query parameters (`?token=` is
// carried to every request), JSON API calls with readable errors, and creating / joining /
// remembering the page's scene.

const params = new URLSearchParams(location.search);

/** The access token of the page URL (`?token=`), if any. */
export const token = params.get("token");

/** A query parameter of the page URL. */
export function param(name) {
  return params.get(name);
}

/** Adds the access token to an API path. */
export function withToken(path) {
  if (!token) return path;
  return path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(token);
}

/** Fetches an API path; throws an Error whose message is the server's `{"error": ...}` text. */
export async function api(path, options = {}) {
  const r = await fetch(withToken(path), options);
  if (!r.ok) {
    let msg = `${options.method || "GET"} ${path}: HTTP ${r.status}`;
    try {
      const j = await r.json();
      if (j && j.error) msg = j.error;
    } catch (_) { /* not JSON */ }
    throw new Error(msg);
  }
  return r;
}

export async function apiJson(path, options = {}) {
  return (await api(path, options)).json();
}

/** The API path of one of a scene's routes: `scenePath(id, "probe")` = /api/scenes/{id}/probe. */
export function scenePath(id, route) {
  return `/api/scenes/${encodeURIComponent(id)}/${route}`;
}

/** Replaces the page URL's query so that it names the scene (a pasted link reopens it). */
export function rememberScene(id) {
  const p = new URLSearchParams(location.search);
  p.set("scene", id);
  p.delete("dataset");
  history.replaceState(null, "", location.pathname + "?" + p.toString());
}

/** Creates a scene for `dataset` (or the store's first one); returns its id. */
export async function createScene(dataset) {
  const body = dataset ? { dataset } : {};
  const j = await apiJson("/api/scenes", {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body),
  });
  return j.id;
}

/** Opens the page's scene: `?scene=` when given, else a new one for `?dataset=` (or the first). */
export async function openScene() {
  let id = param("scene");
  if (id) {
    // A link to a scene that no longer exists (e.g. the server restarted): start a new one.
    try {
      await apiJson("/api/scenes/" + encodeURIComponent(id));
    } catch (e) {
      console.warn(`scene ${id}: ${e.message}; opening a new scene`);
      id = null;
    }
  }
  if (!id) {
    id = await createScene(param("dataset"));
    rememberScene(id);
  }
  return id;
}

/** The URL of the other page (`viewer` ↔ `tf.html`) for the same scene and token. */
export function pageLink(file) {
  const u = new URL(file, location.href);
  u.search = location.search;
  return u.toString();
}
