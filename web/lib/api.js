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

/** Replaces the page URL's query so that it names the scene (a pasted link rejoins it). */
export function rememberScene(id) {
  const p = new URLSearchParams(location.search);
  p.set("scene", id);
  p.delete("dataset");
  p.delete("copy");
  history.replaceState(null, "", location.pathname + "?" + p.toString());
}

/** Creates a scene for `dataset` (or the store's first one), or a copy of scene `copyOf`;
 * returns its id. */
export async function createScene(dataset, copyOf = null) {
  const body = copyOf ? { copy_of: copyOf } : dataset ? { dataset } : {};
  const j = await apiJson("/api/scenes", {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body),
  });
  return j.id;
}

/** Whether a scene exists. */
async function sceneExists(id) {
  try {
    await apiJson("/api/scenes/" + encodeURIComponent(id));
    return true;
  } catch (_) {
    return false;
  }
}

/** Links to a scene: `join` opens the live scene itself (everyone on it sees and changes the
 * same view), `copy` opens an independent copy of it as it is when the link is opened. */
export function sceneLinks(id) {
  const link = (key) => {
    const u = new URL(location.href);
    const p = new URLSearchParams(u.search);
    p.delete("scene");
    p.delete("copy");
    p.delete("dataset");
    p.set(key, id);
    u.search = p.toString();
    return u.toString();
  };
  return { join: link("scene"), copy: link("copy") };
}

/** Opens the page's scene: `?scene=` joins it, `?copy=` starts a copy of it, else a new scene
 * for `?dataset=` (or the first). Returns {id, notice}: the notice says what happened when the
 * link could not be followed as written (a stale link), or that this is a copy. */
export async function openScene() {
  const join = param("scene");
  const copy = param("copy");
  let notice = null;
  let id = null;
  if (join) {
    if (await sceneExists(join)) id = join;
    else notice = `scene ${join} of this link no longer exists (the server was restarted, or the scene was removed): this is a new scene`;
  } else if (copy) {
    if (await sceneExists(copy)) {
      id = await createScene(null, copy);
      notice = `a copy of scene ${copy}: changes here do not reach it (its own link joins it)`;
    } else {
      notice = `scene ${copy}, which this link copies, no longer exists (the server was restarted, or the scene was removed): this is a new scene`;
    }
  }
  if (!id) id = await createScene(param("dataset"));
  if (id !== join) rememberScene(id);
  return { id, notice };
}

/** The URL of the other page (`viewer` ↔ `tf.html`) for the same scene and token. */
export function pageLink(file) {
  const u = new URL(file, location.href);
  u.search = location.search;
  return u.toString();
}
