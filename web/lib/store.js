// A small state store: one plain object of named parts (the viewer keeps the scene state from
// the server and its own UI state in it), replaced part by part with `set`, and `subscribe` to
// hear about the parts a feature needs. No copies are made: whoever sets a part gives it a new
// object (a part changes when its value is not the same object as before).

export class Store {
  constructor(initial = {}) {
    this.state = { ...initial };
    this.subs = [];
  }

  /** The current state (read only: change it with `set`). */
  get() {
    return this.state;
  }

  /** Replaces the parts named in `patch`; then calls, in the order they subscribed, every
   * subscriber to a part whose value changed. */
  set(patch) {
    const prev = this.state;
    const changed = Object.keys(patch).filter((k) => patch[k] !== prev[k]);
    if (!changed.length) return;
    this.state = { ...prev, ...patch };
    for (const s of [...this.subs]) if (s.parts.some((k) => changed.includes(k))) s.fn(this.state, prev);
  }

  /** Calls `fn(state, prev)` whenever one of `parts` changes; returns the unsubscribe function. */
  subscribe(parts, fn) {
    const s = { parts, fn };
    this.subs.push(s);
    return () => (this.subs = this.subs.filter((x) => x !== s));
  }
}
