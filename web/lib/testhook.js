// The test hook of the pages: `window.voltileTest`, a small frozen object of documented
// read-only functions (plus the few actions a test needs) that scripts and the browser tests
// (crates/browser-tests) call instead of reaching into the page's modules. Each page lists its
// functions where it calls `exposeTestHook`; web/README.md documents them.

/** Sets `window.voltileTest` to the given functions (each returns a plain JSON-able value). */
export function exposeTestHook(fns) {
  window.voltileTest = Object.freeze({ ...fns });
}
