// Frame sources: what puts the pictures of the 3D view on its canvas.
//
// The FrameSource interface. A frame source is given
//   - the scene state: store part `scene` (the server's SceneState JSON) and `rev` (its
//     revision), and
//   - the view: store part `view`, {width, height, tile?, eye?} (see view.js);
// it draws each frame on the 3D canvas (`canvas.width × canvas.height` = the view's size) and
// then emits it by setting store part `frame` to the frame's header (the fields of
// crates/protocol/src/frame.rs FrameHeader: seq, rev, refined, width, height, format,
// image_scale, samples_per_voxel, context_level, lens_level, timings {read_ms, transfer_ms,
// histogram_ms, render_ms, encode_ms, wait_ms?}). What follows a frame keys on two fields:
// `rev`, the scene revision the frame shows (roam latency, playback and the deferred slices wait
// for a frame of their revision), and `refined`, set when the frame is of the final quality.
// Methods: `reset()` (a new scene is attached: forget its frames) and `count` (frames drawn
// since). A client-side WebGL2 renderer would be one more source: it would subscribe to `scene`
// and `view`, fetch the bricks it needs over HTTP, render, and emit headers that mean the same
// (timings of its own stages).
//
// ServerFrameSource: frames rendered by the server and streamed over the scene WebSocket. It
// declares the view to the server (the `view` message) and decodes and draws the JPEG/PNG
// frames as they come, one at a time: a frame that arrives while one is decoding waits, and a
// newer one replaces it (frames are never queued up).

export class ServerFrameSource {
  constructor(store, canvas) {
    this.store = store;
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.socket = null;
    this.count = 0;
    this.drawing = false; // a frame is being decoded
    this.queued = null; // the newest frame that arrived meanwhile
    store.subscribe(["view"], (s) => this.socket?.setView(s.view));
  }

  /** Takes the frames of this scene socket (and declares the view on it). */
  connect(socket) {
    this.socket = socket;
    this.reset();
    const v = this.store.get().view;
    if (v) socket.setView(v);
  }

  reset() {
    this.count = 0;
    this.store.set({ frame: null });
  }

  /** A frame from the socket: its header and the encoded image bytes. */
  receive(header, bytes) {
    if (this.drawing) {
      this.queued = [header, bytes];
      return;
    }
    this.drawing = true;
    const blob = new Blob([bytes], { type: header.format === "png" ? "image/png" : "image/jpeg" });
    createImageBitmap(blob)
      .then((bmp) => {
        const { view } = this.store.get();
        const c = this.canvas;
        if (view && (c.width !== view.width || c.height !== view.height)) {
          c.width = view.width;
          c.height = view.height;
        }
        this.ctx.imageSmoothingEnabled = true;
        this.ctx.drawImage(bmp, 0, 0, c.width, c.height);
        bmp.close();
        this.count += 1;
        this.store.set({ frame: header });
      })
      .catch((e) => this.store.set({ error: "cannot decode frame: " + e }))
      .finally(() => {
        this.drawing = false;
        if (this.queued) {
          const [h, b] = this.queued;
          this.queued = null;
          this.receive(h, b);
        }
      });
  }
}
