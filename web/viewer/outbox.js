// Scene events out, coalesced: a drag, a pinch or a slider produces many changes per frame, and
// the outbox sends what has accumulated once per animation frame (or 50 ms, as rAF does not run
// in hidden tabs). Producers (the 3D view's trackball / pan / zoom, the clip planes) keep their
// own pending change and hand it over as events when the outbox flushes, in the order they were
// added. A discrete event (`send`) first flushes what is pending, so that events keep their order.

export class Outbox {
  /** `transmit(event)` sends one event to the scene. */
  constructor(transmit) {
    this.transmit = transmit;
    this.producers = [];
    this.scheduled = false;
  }

  /** Adds a producer: `take()` returns the events to send now (and forgets them), or []. */
  addProducer(take) {
    this.producers.push(take);
  }

  /** Asks for a flush at the next animation frame. */
  schedule() {
    if (this.scheduled) return;
    this.scheduled = true;
    const go = () => {
      if (!this.scheduled) return;
      this.scheduled = false;
      this.flush();
    };
    requestAnimationFrame(go);
    setTimeout(go, 50);
  }

  /** Sends every pending change now. */
  flush() {
    for (const take of this.producers) for (const ev of take()) this.transmit(ev);
  }

  /** Sends one event (after what is pending). */
  send(ev) {
    this.flush();
    this.transmit(ev);
  }
}
