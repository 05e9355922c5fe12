// Collects the page's script errors, unhandled promise rejections and console.error calls in
// `window.voltileErrors` (a classic script, loaded first, so that it sees everything after it).
// The browser tests fail when the list is not empty.
(function () {
  const errors = (window.voltileErrors = []);
  const keep = (what) => {
    if (errors.length < 100) errors.push(String(what));
  };
  window.addEventListener("error", (e) => keep(e.message || (e.target && e.target.src) || "error"), true);
  window.addEventListener("unhandledrejection", (e) => keep("unhandled rejection: " + (e.reason && e.reason.message ? e.reason.message : e.reason)));
  const orig = console.error.bind(console);
  console.error = (...args) => {
    keep(args.map(String).join(" "));
    orig(...args);
  };
})();
