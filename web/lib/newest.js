// "One request in flight, the newest one waiting": the probe, the slice panels and the editor's
// histogram ask the server for what the pointer or the scene wants now; a wish made while a
// request runs replaces any older waiting one, so stale requests are never sent.

/** Returns `submit(job)`: runs `work(job)` (async; it handles its own errors) for one job at a
 * time; a job submitted meanwhile waits, replacing the one that was waiting. */
export function newestWins(work) {
  let busy = false;
  let waiting = null; // {job}
  return async function submit(job) {
    waiting = { job };
    if (busy) return;
    busy = true;
    try {
      while (waiting) {
        const { job: next } = waiting;
        waiting = null;
        await work(next);
      }
    } finally {
      busy = false;
    }
  };
}
