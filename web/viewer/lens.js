// The lens (the box drawn at a finer level) roamed from the keyboard, and the roam latency
// measured here: performance.now() at a lens key press → the first and the refined frame of the
// resulting scene revision drawn on the canvas. The revision is known when the state this
// page's lens event caused comes back (the n-th lens state of this page answers its n-th event).

const LENS_CAUSES = new Set(["move-lens", "resize-lens", "set-lens"]);

/** Returns {move(axis, sign, key), resize(factor, key), roams}: `roams` lists
 * {ms, first_ms, rev, first_timings, refined_timings, key} per measured key press. */
export function setupLens(store, outbox) {
  const roams = [];
  let roam = null; // {t0, seq, rev, first, firstTimings, key} until its refined frame is drawn
  let sent = 0; // lens events sent by this page
  let acked = 0; // of those, the ones whose new state came back

  function lensEvent(ev, key) {
    sent += 1;
    roam = { t0: performance.now(), seq: sent, rev: null, first: null, firstTimings: null, key };
    outbox.send(ev);
  }

  /** One step: a quarter of the lens's side along each axis. */
  function step() {
    const l = store.get().scene?.lens;
    if (!l) return [1, 1, 1];
    return [0, 1, 2].map((a) => Math.max(1, Math.round((l.max[a] - l.min[a]) / 4)));
  }

  store.subscribe(["scene"], ({ change, rev }) => {
    if (!change.mine || !LENS_CAUSES.has(change.cause)) return;
    acked += 1;
    if (roam && roam.rev == null && acked >= roam.seq) roam.rev = rev;
  });

  store.subscribe(["frame"], ({ frame: h }) => {
    if (!h || !roam || roam.rev == null || h.rev < roam.rev) return;
    const now = performance.now();
    if (roam.first == null) {
      roam.first = now - roam.t0;
      roam.firstTimings = h.timings;
    }
    if (h.refined) {
      roams.push({ ms: now - roam.t0, first_ms: roam.first, rev: h.rev, first_timings: roam.firstTimings, refined_timings: h.timings, key: roam.key });
      roam = null;
    }
  });

  return {
    /** Moves the lens one step along `axis` (0..2) in direction `sign`. */
    move(axis, sign, key) {
      const delta = [0, 0, 0];
      delta[axis] = sign * step()[axis];
      lensEvent({ type: "move-lens", delta }, key);
    },
    resize(factor, key) {
      lensEvent({ type: "resize-lens", factor }, key);
    },
    roams,
  };
}
