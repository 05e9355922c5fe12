// DOM and canvas helpers of both pages: element lookup, sizing a canvas's backing store to its
// CSS box in device pixels, and pointer positions relative to an element.

/** The element with this id. */
export const $ = (id) => document.getElementById(id);

/** Sizes a canvas's backing store to its CSS box in device pixels; returns [W, H, dpr]. */
export function fitCanvas(c) {
  const dpr = window.devicePixelRatio || 1;
  const W = Math.max(1, Math.round(c.clientWidth * dpr));
  const H = Math.max(1, Math.round(c.clientHeight * dpr));
  if (c.width !== W || c.height !== H) {
    c.width = W;
    c.height = H;
  }
  return [W, H, dpr];
}

/** A pointer event's position in an element, in device pixels from its top-left: [x, y, dpr]. */
export function devicePos(e, el) {
  const b = el.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  return [(e.clientX - b.left) * dpr, (e.clientY - b.top) * dpr, dpr];
}

/** A pointer event's position as fractions of an element's box: [fx, fy], 0..1 from the
 * top-left corner (outside the box: below 0 or above 1). */
export function boxFraction(e, el) {
  const r = el.getBoundingClientRect();
  return [(e.clientX - r.left) / r.width, (e.clientY - r.top) / r.height];
}
