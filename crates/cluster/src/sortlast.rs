//! Sort-last compositing over a [`Fabric`]: every rank holds the premultiplied image of its
//! brick ([`voltile_render::render_brick`]; rank `r` renders brick `r` of a
//! [`voltile_render::KdBricks`] split), and radix-k (Peterka et al. 2009, IceT's default)
//! puts them together in visibility order.
//!
//! Radix-k: the ranks' numbers are read as digits, one per round, of the group sizes
//! [`radix_rounds`] gives (each `k` ≤ the radix). In a round, the `k` ranks that differ only
//! in that round's digit form a group. Each rank cuts the pixels it holds into `k` parts,
//! keeps the part of its digit, sends part `j` to the group's rank with digit `j`, and
//! composites what the others sent it for its part in visibility order. Before round `r` a
//! rank holds the composite of a kd subtree (the ranks that agree with it in the later
//! digits); a group's subtrees lie one behind the other, ordered by their ranks' places in
//! [`voltile_render::KdBricks::front_to_back`]. After the last round each rank holds `1/N`
//! of the pixels, fully composited, and the display rank (0 for `voltile render`, a tile's
//! display rank on a wall) gathers them, each rank finishing its own pixels over the
//! background first (RGBA8 travels).
//! - Groups of 2 are binary swap (Ma et al. 1994): `log2 N` rounds of one partner each. One
//!   group of `N` is direct send: one round, every rank sending to every other. Fewer rounds
//!   mean fewer waits for a partner to be scheduled, which is what costs when ranks share
//!   cores; larger groups mean more, smaller messages per round. The default radix is
//!   IceT's, 8 ([`DEFAULT_RADIX`]).
//! - Only what can hold anything travels: an image names the rectangle its brick projects to
//!   ([`voltile_render::PremultipliedImage::busy`]), and of a part only its spans of
//!   non-empty pixels inside that rectangle are sent, at 16-bit fixed point (transparent
//!   pixels change nothing under "over" either way; 1/65535 steps are far below the image's
//!   1/255). Finishing, too, looks only inside the rectangle; the rest is the background.
//!
//! Every wait is bounded: the rank-ready meeting before compositing ([`ready_together`]),
//! each exchange and the gather name a rank that does not answer in time and end the job
//! (the MPI fabric logs the rank and calls `MPI_Abort`), so a rank that dies or hangs during
//! compositing never hangs the others.

use crate::{Fabric, WallError};
use std::time::Duration;
use voltile_render::{Frame, PremultipliedImage, composite_over, composite_under, finish_span};

/// Bytes of a piece's header: its first pixel and its number of spans, u64 little-endian each.
const HEADER: usize = 16;

/// A premultiplied value as it travels: fixed point, 1/65535 steps (far below the 1/255 of
/// the image).
fn quantize(v: f32) -> u16 {
    (v.clamp(0.0, 1.0) * 65535.0 + 0.5) as u16
}

/// The least value [`quantize`] does not make 0: a pixel with every value below it travels
/// as nothing.
const LEAST: f32 = 0.5 / 65535.0;

/// The pixels of an image `w` wide that may hold anything: columns `x0..x1` of rows `y0..y1`
/// (none when either range is empty). Outside, every pixel is transparent, so compositing
/// and finishing look only inside (a brick's image is its projection's rectangle).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Busy {
    w: usize,
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
}

impl Busy {
    /// The image's own rectangle ([`PremultipliedImage::busy`]), clipped to the image.
    fn of(img: &PremultipliedImage) -> Busy {
        let (w, h) = (img.width as usize, img.height as usize);
        let r = img.busy;
        let x0 = (r.x as usize).min(w);
        let y0 = (r.y as usize).min(h);
        Busy {
            w,
            x0,
            x1: (x0 + r.width as usize).min(w),
            y0,
            y1: (y0 + r.height as usize).min(h),
        }
    }

    fn is_empty(&self) -> bool {
        self.x0 >= self.x1 || self.y0 >= self.y1
    }

    /// The rectangle's rows as pixel ranges `(a, b)`, cut to the pixels `lo..hi`.
    fn segments(self, (lo, hi): (usize, usize)) -> impl Iterator<Item = (usize, usize)> {
        let Busy { w, x0, x1, y0, y1 } = self;
        let rows = if self.is_empty() || w == 0 {
            0..0
        } else {
            y0.max(lo / w)..y1.min(hi.div_ceil(w))
        };
        rows.filter_map(move |y| {
            let (a, b) = ((y * w + x0).max(lo), (y * w + x1).min(hi));
            (a < b).then_some((a, b))
        })
    }

    /// The smallest rectangle holding both.
    fn union(self, o: Busy) -> Busy {
        if self.is_empty() {
            return o;
        }
        if o.is_empty() {
            return self;
        }
        Busy {
            w: self.w,
            x0: self.x0.min(o.x0),
            x1: self.x1.max(o.x1),
            y0: self.y0.min(o.y0),
            y1: self.y1.max(o.y1),
        }
    }

    /// The rectangle around pixel spans `(first pixel, length)` of an image `w` wide.
    fn around(spans: &[(usize, usize)], w: usize) -> Busy {
        let mut b = Busy {
            w,
            x0: 0,
            x1: 0,
            y0: 0,
            y1: 0,
        };
        for &(start, len) in spans {
            let last = start + len - 1;
            let (ya, yb) = (start / w, last / w);
            let (xa, xb) = if ya == yb {
                (start % w, last % w + 1)
            } else {
                (0, w)
            };
            b = b.union(Busy {
                w,
                x0: xa,
                x1: xb,
                y0: ya,
                y1: yb + 1,
            });
        }
        b
    }
}

/// What travels of the pixels `give` of `rgba` (an image, four values per pixel): the spans
/// of pixels with anything in them, looked for only inside `busy` (at 16-bit fixed point;
/// transparent pixels change nothing under "over" either way) as a message: header (the
/// first pixel of `give` and the number of spans), `(start − first, length)` per span as u32
/// pairs, then the spans' values as u16.
fn encode(rgba: &[f32], busy: Busy, give: (usize, usize)) -> Vec<u8> {
    let first = give.0;
    let mut spans: Vec<(u32, u32)> = Vec::new();
    let most: usize = busy.segments(give).map(|(a, b)| b - a).sum();
    let mut values: Vec<u16> = Vec::with_capacity(most * 4);
    let close = |from: usize, to: usize, spans: &mut Vec<(u32, u32)>| {
        spans.push(((from - first) as u32, (to - from) as u32));
    };
    for (a, b) in busy.segments(give) {
        let mut open = None;
        for (i, c) in rgba[a * 4..b * 4].chunks_exact(4).enumerate() {
            if c.iter().all(|&v| v < LEAST) {
                if let Some(s) = open.take() {
                    close(s, a + i, &mut spans);
                }
                continue;
            }
            open.get_or_insert(a + i);
            values.extend_from_slice(&[
                quantize(c[0]),
                quantize(c[1]),
                quantize(c[2]),
                quantize(c[3]),
            ]);
        }
        if let Some(s) = open {
            close(s, b, &mut spans);
        }
    }
    let mut out = Vec::with_capacity(HEADER + spans.len() * 8 + values.len() * 2);
    out.extend_from_slice(&(first as u64).to_le_bytes());
    out.extend_from_slice(&(spans.len() as u64).to_le_bytes());
    for (start, len) in &spans {
        out.extend_from_slice(&start.to_le_bytes());
        out.extend_from_slice(&len.to_le_bytes());
    }
    out.extend_from_slice(bytemuck::cast_slice(&values));
    out
}

/// A piece from [`encode`]: its spans (first pixel in the image, length) and their values,
/// checked to lie in the pixels `range` of an image (a peer's message is data, not trusted).
struct Piece<'a> {
    spans: Vec<(usize, usize)>,
    /// The values, u16 little-endian, as they came (not copied).
    values: &'a [u8],
}

fn decode(msg: &[u8], range: (usize, usize), from: usize) -> Result<Piece<'_>, WallError> {
    let bad = |why: String| WallError::Fabric(format!("a piece of image from rank {from}: {why}"));
    let word = |at: usize| -> Option<u64> {
        let mut w = [0u8; 8];
        w.copy_from_slice(msg.get(at..at + 8)?);
        Some(u64::from_le_bytes(w))
    };
    let (Some(first), Some(nspans)) = (word(0), word(8)) else {
        return Err(bad(format!("{} bytes, shorter than its header", msg.len())));
    };
    let table = usize::try_from(nspans)
        .ok()
        .and_then(|n| n.checked_mul(8))
        .and_then(|t| t.checked_add(HEADER))
        .filter(|&t| t <= msg.len())
        .ok_or_else(|| bad(format!("{nspans} spans in {} bytes", msg.len())))?;
    let first = usize::try_from(first).map_err(|_| bad(format!("first pixel {first}")))?;
    let mut spans = Vec::new();
    let mut end = range.0;
    let mut total = 0usize;
    for i in (HEADER..table).step_by(8) {
        let half = |at: usize| {
            let mut w = [0u8; 4];
            w.copy_from_slice(&msg[at..at + 4]);
            u32::from_le_bytes(w) as usize
        };
        let (start, len) = (first.saturating_add(half(i)), half(i + 4));
        if start < end || start.saturating_add(len) > range.1 || len == 0 {
            return Err(bad(format!(
                "span {start}+{len} out of order or outside the expected {}..{}",
                range.0, range.1
            )));
        }
        end = start + len;
        total += len;
        spans.push((start, len));
    }
    let body = &msg[table..];
    if body.len() != total * 8 {
        return Err(bad(format!(
            "{} bytes of values for {total} pixels",
            body.len()
        )));
    }
    Ok(Piece {
        spans,
        values: body,
    })
}

/// Composites a piece into `image` (premultiplied RGBA f32, the whole image's pixels): the
/// piece in front ("over") when `piece_in_front`, else behind.
fn composite_piece(image: &mut [f32], piece: &Piece<'_>, piece_in_front: bool) {
    let scale = 1.0 / 65535.0;
    let mut at = 0;
    let mut theirs = [0.0f32; 64];
    for &(start, len) in &piece.spans {
        // In blocks of 16 pixels through a small buffer of floats.
        let mut done = 0;
        while done < len {
            let k = (len - done).min(16);
            let src = &piece.values[(at + done) * 8..(at + done + k) * 8];
            for (t, q) in theirs.iter_mut().zip(src.chunks_exact(2)) {
                *t = u16::from_le_bytes([q[0], q[1]]) as f32 * scale;
            }
            let mine = &mut image[(start + done) * 4..(start + done + k) * 4];
            if piece_in_front {
                composite_under(mine, &theirs[..k * 4]);
            } else {
                composite_over(mine, &theirs[..k * 4]);
            }
            done += k;
        }
        at += len;
    }
}

/// The bytes of one rank's part of a composite, for the timings.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SwapStats {
    /// Bytes this rank sent (exchanges and its gathered piece).
    pub bytes_sent: u64,
}

/// The group size of radix-k that IceT chooses by default ("magic k"), and ours: a job of
/// up to 8 ranks composites in one round (direct send), larger jobs in rounds of 8.
pub const DEFAULT_RADIX: usize = 8;

/// The group sizes of the rounds of radix-k for a job of `size` ranks (a power of two) and
/// groups of at most `radix` ranks (a power of two, at least 2): as many rounds of `radix` as
/// fit, then one of what is left. `radix` 2 is binary swap.
pub fn radix_rounds(size: usize, radix: usize) -> Vec<usize> {
    let radix = radix.max(2);
    let mut rounds = Vec::new();
    let mut left = size.max(1);
    while left > 1 {
        let k = radix.min(left);
        rounds.push(k);
        left /= k;
    }
    rounds
}

/// Radix-k compositing of this rank's brick image (see the module notes); on rank `display`
/// the whole composited frame, each pixel put over the straight RGBA `background` (every rank
/// finishes its own piece, and the pieces travel to `display` as RGBA8), `None` on the
/// others.
/// `order`: the bricks front to back ([`voltile_render::KdBricks::front_to_back`]; rank `r`
/// holds brick `r`), `radix`: the largest group ([`radix_rounds`]). The job's size must be a
/// power of two and `order` a permutation of its ranks, every image of the same size. A wait
/// in round `r` lasts at most `(r + 1)·timeout` (the gather's one more), so that of the
/// ranks waiting, those that waited on the rank that stopped are the first to say so.
pub fn composite_radix_k(
    fabric: &dyn Fabric,
    image: PremultipliedImage,
    order: &[usize],
    radix: usize,
    display: usize,
    background: [f32; 4],
    timeout: Duration,
) -> Result<(Option<Frame>, SwapStats), WallError> {
    let (rank, size) = (fabric.rank(), fabric.size());
    if display >= size {
        return Err(WallError::Fabric(format!(
            "sort-last compositing onto rank {display} of a job of {size}"
        )));
    }
    let (w, h) = (image.width, image.height);
    let rounds = radix_rounds(size, radix);
    let (image, busy, (lo, hi), mut stats) =
        radix_k_rounds(fabric, image, order, &rounds, timeout)?;
    // This rank's piece, finished: RGBA8 of the rows lo..hi holding anything (from pixel
    // `a`), the background elsewhere.
    let mut bg = [0u8; 4];
    finish_span(&[0.0; 4], background, &mut bg);
    let segments: Vec<_> = busy.segments((lo, hi)).collect();
    let a = segments.first().map_or(lo, |s| s.0);
    let b = segments.last().map_or(lo, |s| s.1);
    let mut piece: Vec<u8> = bg.repeat(b - a);
    for &(sa, sb) in &segments {
        finish_span(
            &image.rgba[sa * 4..sb * 4],
            background,
            &mut piece[(sa - a) * 4..(sb - a) * 4],
        );
    }
    let gather_wait = timeout * (rounds.len() as u32 + 1);
    if rank != display {
        let mut msg = Vec::with_capacity(8 + piece.len());
        msg.extend_from_slice(&(a as u64).to_le_bytes());
        msg.extend_from_slice(&piece);
        stats.bytes_sent += msg.len() as u64;
        fabric.send(display, &msg, gather_wait)?;
        return Ok((None, stats));
    }
    let mut out = Frame::new(w, h);
    for px in out.pixels.chunks_exact_mut(4) {
        px.copy_from_slice(&bg);
    }
    out.pixels[a * 4..b * 4].copy_from_slice(&piece);
    let npx = w as usize * h as usize;
    for from in (0..size).filter(|&r| r != display) {
        let got = fabric.receive(from, gather_wait)?;
        let (lo, hi) = final_range(from, &rounds, npx);
        let start = got
            .get(..8)
            .map(|b| u64::from_le_bytes(b.try_into().unwrap_or_default()));
        let body = got.get(8..).unwrap_or_default();
        let fits = start
            .and_then(|s| usize::try_from(s).ok())
            .filter(|&s| body.len() % 4 == 0 && s >= lo && s.saturating_add(body.len() / 4) <= hi);
        let Some(start) = fits else {
            return Err(WallError::Fabric(format!(
                "rank {from} sent {} bytes, not a run of finished pixels in its {lo}..{hi}",
                got.len()
            )));
        };
        out.pixels[start * 4..start * 4 + body.len()].copy_from_slice(body);
    }
    Ok((Some(out), stats))
}

/// The part `j` of `k` of the pixels `lo..hi`.
fn part((lo, hi): (usize, usize), j: usize, k: usize) -> (usize, usize) {
    let n = hi - lo;
    (lo + n * j / k, lo + n * (j + 1) / k)
}

/// The rounds of radix-k (group sizes `rounds`): this rank's image, composited in the
/// pixels it holds at the end (the range returned; elsewhere what was left of it), where in
/// that range anything may be, and the bytes it sent.
fn radix_k_rounds(
    fabric: &dyn Fabric,
    mut image: PremultipliedImage,
    order: &[usize],
    rounds: &[usize],
    timeout: Duration,
) -> Result<(PremultipliedImage, Busy, (usize, usize), SwapStats), WallError> {
    let (rank, size) = (fabric.rank(), fabric.size());
    let mut seen = vec![false; size];
    for &b in order {
        if let Some(s) = seen.get_mut(b) {
            *s = true;
        }
    }
    if !size.is_power_of_two() || order.len() != size || seen.contains(&false) {
        return Err(WallError::Fabric(format!(
            "sort-last compositing needs a power-of-two job and each of its ranks once in the \
             visibility order: {size} ranks, order {order:?}"
        )));
    }
    // Where each brick is in the visibility order.
    let mut place = vec![0usize; size];
    for (i, &b) in order.iter().enumerate() {
        place[b] = i;
    }
    let mut stats = SwapStats::default();
    let w = image.width as usize;
    let npx = w * image.height as usize;
    let mut busy = Busy::of(&image);
    let mut range = (0usize, npx);
    let mut stride = 1;
    for (r, &k) in rounds.iter().enumerate() {
        // The group: the ranks that differ from this one in this round's digit only. Each
        // holds the composite of a kd subtree (the ranks that agree with it in every later
        // digit), and the subtrees of a group lie one behind the other in the visibility
        // order, in the order of their ranks' places in it.
        let digit = rank / stride % k;
        let others: Vec<usize> = (0..k).filter(|&j| j != digit).collect();
        let peers: Vec<usize> = others
            .iter()
            .map(|&j| rank - digit * stride + j * stride)
            .collect();
        let msgs: Vec<Vec<u8>> = others
            .iter()
            .map(|&j| encode(&image.rgba, busy, part(range, j, k)))
            .collect();
        let sends: Vec<(usize, &[u8])> = peers
            .iter()
            .copied()
            .zip(msgs.iter().map(|m| m.as_slice()))
            .collect();
        stats.bytes_sent += msgs.iter().map(|m| m.len() as u64).sum::<u64>();
        let keep = part(range, digit, k);
        // Later rounds wait longer: the ranks that wait on a rank that stopped say so first,
        // before the ranks waiting on them would blame them.
        let got = fabric.exchange(&sends, &peers, timeout * (r as u32 + 1))?;
        let mut pieces = Vec::with_capacity(got.len());
        for (msg, &from) in got.iter().zip(&peers) {
            pieces.push((place[from], decode(msg, keep, from)?));
        }
        // Around this rank's own part outwards: the pieces in front of it nearest first, each
        // put in front; those behind nearest first, each put behind ("over" is associative).
        let mine = place[rank];
        pieces.sort_by_key(|(p, _)| if *p < mine { mine - p } else { p - mine });
        for (p, piece) in &pieces {
            composite_piece(&mut image.rgba, piece, *p < mine);
            busy = busy.union(Busy::around(&piece.spans, w));
        }
        range = keep;
        stride *= k;
    }
    Ok((image, busy, range, stats))
}

/// The pixels rank `rank` holds after the rounds of radix-k (group sizes `rounds`) of `npx`
/// pixels.
fn final_range(rank: usize, rounds: &[usize], npx: usize) -> (usize, usize) {
    let mut range = (0, npx);
    let mut stride = 1;
    for &k in rounds {
        range = part(range, rank / stride % k, k);
        stride *= k;
    }
    range
}

/// One rank's report at the meeting before compositing: whether its brick rendered (else
/// why not), how long reading and rendering took, and the bytes of volume it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadyReport {
    pub error: Option<String>,
    pub read_ms: f64,
    pub render_ms: f64,
    pub volume_bytes: u64,
}

/// Bytes of a [`ReadyReport`] before its error text.
const REPORT_HEADER: usize = 24;

impl ReadyReport {
    fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(&self.read_ms.to_le_bytes());
        out.extend_from_slice(&self.render_ms.to_le_bytes());
        out.extend_from_slice(&self.volume_bytes.to_le_bytes());
        if let Some(e) = &self.error {
            out.extend_from_slice(e.as_bytes());
        }
        out
    }

    fn from_bytes(b: &[u8], from: usize) -> Result<ReadyReport, WallError> {
        let word = |s: Option<&[u8]>| {
            let mut w = [0u8; 8];
            w.copy_from_slice(s?);
            Some(w)
        };
        let (Some(read), Some(render), Some(bytes)) = (
            word(b.get(0..8)),
            word(b.get(8..16)),
            word(b.get(16..REPORT_HEADER)),
        ) else {
            return Err(WallError::Fabric(format!(
                "rank {from}'s report has {} bytes, fewer than {REPORT_HEADER}",
                b.len()
            )));
        };
        let text = String::from_utf8_lossy(&b[REPORT_HEADER..]).into_owned();
        Ok(ReadyReport {
            error: (!text.is_empty()).then_some(text),
            read_ms: f64::from_le_bytes(read),
            render_ms: f64::from_le_bytes(render),
            volume_bytes: u64::from_le_bytes(bytes),
        })
    }
}

/// What the meeting before compositing tells a rank ([`ready_together`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Meeting {
    /// Every rank's report, in rank order, on rank 0; empty on the others.
    pub reports: Vec<ReadyReport>,
    /// The slowest rank's read + render time, ms (on every rank: what the next meeting may
    /// have to wait for).
    pub slowest_ms: f64,
}

/// The meeting of every rank after rendering, before compositing (what makes the
/// compositing time a time of its own): every rank's report at rank 0, and rank 0's verdict
/// back, each wait at most `timeout`. When a rank failed, every rank returns
/// [`WallError::Failed`] naming the lowest such rank and why.
pub fn ready_together(
    fabric: &dyn Fabric,
    mine: ReadyReport,
    timeout: Duration,
) -> Result<Meeting, WallError> {
    let (rank, size) = (fabric.rank(), fabric.size());
    let word = |b: Option<&[u8]>| -> Option<[u8; 8]> {
        let mut w = [0u8; 8];
        w.copy_from_slice(b?);
        Some(w)
    };
    if rank != 0 {
        fabric.send(0, &mine.to_bytes(), timeout)?;
        let verdict = fabric.receive(0, timeout)?;
        return match verdict.split_first() {
            Some((0, rest)) => Ok(Meeting {
                reports: Vec::new(),
                slowest_ms: word(rest.get(0..8)).map_or(0.0, f64::from_le_bytes),
            }),
            Some((_, rest)) => Err(WallError::Failed {
                rank: word(rest.get(0..8)).map_or(0, |w| u64::from_le_bytes(w) as usize),
                why: String::from_utf8_lossy(rest.get(8..).unwrap_or_default()).into_owned(),
            }),
            None => Err(WallError::Fabric("an empty verdict from rank 0".into())),
        };
    }
    let mut all = vec![mine];
    for from in 1..size {
        let got = fabric.receive(from, timeout)?;
        all.push(ReadyReport::from_bytes(&got, from)?);
    }
    let failed = all
        .iter()
        .enumerate()
        .find_map(|(r, rep)| rep.error.clone().map(|e| (r, e)));
    let slowest_ms = all
        .iter()
        .map(|r| r.read_ms + r.render_ms)
        .fold(0.0f64, f64::max);
    let verdict = match &failed {
        None => {
            let mut v = vec![0u8];
            v.extend_from_slice(&slowest_ms.to_le_bytes());
            v
        }
        Some((r, why)) => {
            let mut v = vec![1u8];
            v.extend_from_slice(&(*r as u64).to_le_bytes());
            v.extend_from_slice(why.as_bytes());
            v
        }
    };
    for to in 1..size {
        fabric.send(to, &verdict, timeout)?;
    }
    match failed {
        None => Ok(Meeting {
            reports: all,
            slowest_ms,
        }),
        Some((rank, why)) => Err(WallError::Failed { rank, why }),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::sync::Mutex;
    use std::sync::mpsc::{Receiver, Sender, channel};
    use voltile_core::camera::PixelRect;

    /// A job of `n` threads: a channel from every rank to every other.
    struct Threads {
        rank: usize,
        size: usize,
        to: Vec<Sender<Vec<u8>>>,
        from: Vec<Mutex<Receiver<Vec<u8>>>>,
    }

    fn job(n: usize) -> Vec<Threads> {
        // chans[a][b]: a → b.
        let mut tx: Vec<Vec<Option<Sender<Vec<u8>>>>> = (0..n).map(|_| vec![None; n]).collect();
        let mut rx: Vec<Vec<Option<Receiver<Vec<u8>>>>> =
            (0..n).map(|_| (0..n).map(|_| None).collect()).collect();
        for a in 0..n {
            for b in 0..n {
                let (t, r) = channel();
                tx[a][b] = Some(t);
                rx[b][a] = Some(r);
            }
        }
        (0..n)
            .map(|rank| Threads {
                rank,
                size: n,
                to: tx[rank].iter_mut().map(|t| t.take().unwrap()).collect(),
                from: rx[rank]
                    .iter_mut()
                    .map(|r| Mutex::new(r.take().unwrap()))
                    .collect(),
            })
            .collect()
    }

    impl Fabric for Threads {
        fn rank(&self) -> usize {
            self.rank
        }
        fn size(&self) -> usize {
            self.size
        }
        fn broadcast(&self, _: &mut Vec<u8>, _: Duration) -> Result<(), WallError> {
            Err(WallError::Fabric("not in these tests".into()))
        }
        fn gather(&self, _: &[u8], _: Duration) -> Result<Vec<Vec<u8>>, WallError> {
            Err(WallError::Fabric("not in these tests".into()))
        }
        fn first_failure(&self, _: bool) -> Result<Option<usize>, WallError> {
            Err(WallError::Fabric("not in these tests".into()))
        }
        fn abort(&self, code: i32) -> ! {
            panic!("abort({code})")
        }
        fn send(&self, peer: usize, bytes: &[u8], _: Duration) -> Result<(), WallError> {
            self.to[peer]
                .send(bytes.to_vec())
                .map_err(|_| WallError::Fabric(format!("rank {peer} is gone")))
        }
        fn receive(&self, peer: usize, timeout: Duration) -> Result<Vec<u8>, WallError> {
            self.from[peer]
                .lock()
                .unwrap()
                .recv_timeout(timeout)
                .map_err(|_| WallError::Silent {
                    this: self.rank,
                    peer,
                    timeout,
                })
        }
        fn exchange(
            &self,
            sends: &[(usize, &[u8])],
            from: &[usize],
            timeout: Duration,
        ) -> Result<Vec<Vec<u8>>, WallError> {
            for (peer, bytes) in sends {
                self.send(*peer, bytes, timeout)?;
            }
            from.iter().map(|&p| self.receive(p, timeout)).collect()
        }
    }

    /// A brick image: something in a rectangle of rows and columns that depends on the rank
    /// (bricks cover parts of the screen), which its `busy` names (rank 6's image is empty:
    /// a brick out of view), premultiplied (each colour ≤ its alpha).
    fn image(rank: usize, w: u32, h: u32) -> PremultipliedImage {
        let mut img = PremultipliedImage::new(w, h);
        let (x0, x1) = (rank % 5, w as usize - rank % 4);
        let (y0, y1) = (rank % 3, h as usize - rank % 2);
        if rank == 6 {
            img.busy = PixelRect::new(0, 0, 0, 0);
            return img;
        }
        img.busy = PixelRect::new(x0 as u32, y0 as u32, (x1 - x0) as u32, (y1 - y0) as u32);
        for y in y0..y1 {
            for x in x0..x1 {
                if (x + 3 * rank) % 11 < 7 {
                    let a = ((x * 7 + y * 13 + rank * 29) % 100) as f32 / 110.0;
                    let i = (y * w as usize + x) * 4;
                    img.rgba[i..i + 4].copy_from_slice(&[
                        a * ((rank % 3) as f32 / 2.0),
                        a * ((x % 5) as f32 / 4.0),
                        a * 0.5,
                        a,
                    ]);
                }
            }
        }
        img
    }

    /// The reference: every image "over" the next, in the visibility order, one by one.
    fn reference(order: &[usize], w: u32, h: u32) -> PremultipliedImage {
        let mut acc = PremultipliedImage::new(w, h);
        for &b in order {
            composite_over(&mut acc.rgba, &image(b, w, h).rgba);
        }
        acc
    }

    /// The background of the tests' frames.
    const BG: [f32; 4] = [0.1, 0.2, 0.3, 1.0];

    /// Radix-k over a job of 1, 2, 4 and 8 threads, in groups of 2 (binary swap), 4 and 8
    /// (direct send), equals compositing every image one by one in the visibility order
    /// (brute force), for several kd visibility orders: each rank's final piece within float
    /// rounding (only the association of "over" differs), the frame gathered on rank 0 within
    /// one level.
    #[test]
    fn radix_k_equals_compositing_in_visibility_order() {
        let (w, h) = (23u32, 9u32);
        let t = Duration::from_secs(20);
        for rounds in 0..=3usize {
            let n = 1 << rounds;
            for pattern in [0u64, u64::MAX, 0b1011_0110_1001, 0x5a5a_5a5a] {
                // Which half is in front at the node of round r holding rank i (the ranks
                // sharing the bits above r), from a bit of the pattern per node.
                let front_low = |i: usize, r: usize| {
                    let node = (i >> (r + 1)) + (1 << (rounds - 1 - r)) - 1;
                    (pattern >> (node % 64)) & 1 == 1
                };
                // The visibility order those choices give: split from the root down.
                let mut order = vec![0usize];
                for r in (0..rounds).rev() {
                    order = order
                        .into_iter()
                        .flat_map(|i| {
                            let hi = i | (1 << r);
                            if front_low(i, r) { [i, hi] } else { [hi, i] }
                        })
                        .collect();
                }
                let truth = reference(&order, w, h);
                for radix in [2, 4, 8] {
                    let groups = radix_rounds(n, radix);
                    let order = &order;
                    let ranks = job(n);
                    let pieces: Vec<_> = std::thread::scope(|s| {
                        let hs: Vec<_> = ranks
                            .iter()
                            .map(|f| {
                                let g = &groups;
                                s.spawn(move || radix_k_rounds(f, image(f.rank, w, h), order, g, t))
                            })
                            .collect();
                        hs.into_iter().map(|h| h.join().unwrap().unwrap()).collect()
                    });
                    for (rank, (img, busy, (lo, hi), _)) in pieces.iter().enumerate() {
                        // Outside the rectangle the rank says may hold anything, nothing is.
                        let outside = (*lo..*hi)
                            .filter(|&i| !busy.segments((i, i + 1)).any(|_| true))
                            .all(|i| img.rgba[i * 4..i * 4 + 4] == [0.0; 4]);
                        assert!(
                            outside,
                            "{n} ranks, rank {rank}: a busy pixel outside {busy:?}"
                        );
                        assert_eq!((*lo, *hi), final_range(rank, &groups, (w * h) as usize));
                        let worst = img.rgba[lo * 4..hi * 4]
                            .iter()
                            .zip(&truth.rgba[lo * 4..hi * 4])
                            .map(|(a, b)| (a - b).abs())
                            .fold(0.0f32, f32::max);
                        // The pieces travel at 16 bits: within a few steps of 1/65535.
                        assert!(
                            worst < 1e-4,
                            "{n} ranks, radix {radix}, pattern {pattern:x}, rank {rank}: {worst}"
                        );
                    }
                    // The ranks' final pieces tile the image.
                    let mut ends: Vec<_> = pieces.iter().map(|p| p.2).collect();
                    ends.sort();
                    assert_eq!(ends.first().map(|e| e.0), Some(0));
                    assert!(ends.windows(2).all(|e| e[0].1 == e[1].0), "{ends:?}");
                    // Gathered on the last rank (a wall tile's display rank may be any).
                    let display = n - 1;
                    let ranks = job(n);
                    let frames: Vec<Option<Frame>> = std::thread::scope(|s| {
                        let hs: Vec<_> = ranks
                            .iter()
                            .map(|f| {
                                s.spawn(move || {
                                    composite_radix_k(
                                        f,
                                        image(f.rank, w, h),
                                        order,
                                        radix,
                                        display,
                                        BG,
                                        t,
                                    )
                                })
                            })
                            .collect();
                        hs.into_iter()
                            .map(|h| h.join().unwrap().unwrap().0)
                            .collect()
                    });
                    assert!(frames[..display].iter().all(Option::is_none));
                    let got = frames[display].as_ref().unwrap();
                    let want = truth.finish(BG);
                    let off = got
                        .pixels
                        .iter()
                        .zip(&want.pixels)
                        .map(|(a, b)| a.abs_diff(*b))
                        .max()
                        .unwrap();
                    assert!(
                        off <= 1,
                        "{n} ranks, radix {radix}, pattern {pattern:x}: {off}"
                    );
                }
                // Not vacuous: the order matters for these images.
                if n > 1 {
                    let mut rev = order.clone();
                    rev.reverse();
                    let other = reference(&rev, w, h);
                    let d = other
                        .rgba
                        .iter()
                        .zip(&truth.rgba)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0f32, f32::max);
                    assert!(d > 0.01, "{n}: {d}");
                }
            }
        }
    }

    /// A rank that never answers: its partner names it after the timeout instead of waiting
    /// for ever; a rank whose brick failed stops every rank with its message.
    #[test]
    fn a_silent_rank_is_named_and_a_failed_one_stops_all() {
        let t = Duration::from_millis(300);
        // The errors of ranks 0, 1 and 2 of a job of 4 whose rank 3 never composites.
        let without_rank_3 = |radix: usize| -> Vec<String> {
            let ranks = job(4);
            std::thread::scope(|s| {
                let handles: Vec<_> = ranks
                    .iter()
                    .filter(|f| f.rank != 3)
                    .map(|f| {
                        s.spawn(move || {
                            let img = image(f.rank, 8, 4);
                            composite_radix_k(f, img, &[2, 3, 0, 1], radix, 0, BG, t)
                                .map(|_| ())
                                .unwrap_err()
                                .to_string()
                        })
                    })
                    .collect();
                handles.into_iter().map(|h| h.join().unwrap()).collect()
            })
        };
        let errs = without_rank_3(2);
        // Rank 2 waited for rank 3 in round 0; ranks 0 and 1 then waited for rank 2.
        assert!(
            errs[2].contains("rank 2: rank 3 did not answer within 0.3 s"),
            "{errs:?}"
        );
        assert!(errs[0].contains("rank 0: rank 1") || errs[0].contains("rank 0: rank 2"));
        // In one round of four (direct send), every rank waits on rank 3 and names it.
        let errs = without_rank_3(4);
        for (r, e) in errs.iter().enumerate() {
            assert!(
                e.contains(&format!("rank {r}: rank 3 did not answer")),
                "{errs:?}"
            );
        }

        let ranks = job(4);
        let errs: Vec<String> = std::thread::scope(|s| {
            let handles: Vec<_> = ranks
                .iter()
                .map(|f| {
                    s.spawn(move || {
                        let rep = ReadyReport {
                            error: (f.rank == 2).then(|| "brick 2: no such level".to_string()),
                            read_ms: 1.0,
                            render_ms: 2.0,
                            volume_bytes: 3,
                        };
                        ready_together(f, rep, Duration::from_secs(20))
                            .unwrap_err()
                            .to_string()
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for e in &errs {
            assert_eq!(e, "rank 2 failed: brick 2: no such level");
        }

        // When all are ready: every rank learns the slowest rank's time, rank 0 the reports.
        let ranks = job(4);
        let met: Vec<Meeting> = std::thread::scope(|s| {
            let handles: Vec<_> = ranks
                .iter()
                .map(|f| {
                    s.spawn(move || {
                        let rep = ReadyReport {
                            error: None,
                            read_ms: 1.0,
                            render_ms: 10.0 * f.rank as f64,
                            volume_bytes: f.rank as u64,
                        };
                        ready_together(f, rep, Duration::from_secs(20)).unwrap()
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert!(met.iter().all(|m| m.slowest_ms == 31.0), "{met:?}");
        let bytes: Vec<u64> = met[0].reports.iter().map(|r| r.volume_bytes).collect();
        assert_eq!(bytes, vec![0, 1, 2, 3]);
        assert!(met[1..].iter().all(|m| m.reports.is_empty()));
    }

    /// Pieces: only the spans of non-empty pixels inside the busy rectangle travel, at 16
    /// bits, and a piece outside its range is refused.
    #[test]
    fn pieces_carry_the_busy_spans_and_are_checked() {
        // Two rows of 55 pixels; the range 100..110 is pixels 45..55 of row 1.
        let mut v = vec![0.0f32; 110 * 4];
        v[413] = 0.5; // pixel 103
        v[422] = 0.25; // pixel 105
        v[424] = 1.0; // pixel 106
        v[436] = 0.75; // pixel 109: outside the busy columns below
        let busy = Busy {
            w: 55,
            x0: 0,
            x1: 53,
            y0: 0,
            y1: 2,
        };
        let msg = encode(&v, busy, (100, 110));
        assert_eq!(msg.len(), HEADER + 2 * 8 + 3 * 8);
        let p = decode(&msg, (100, 110), 1).unwrap();
        assert_eq!(p.spans, vec![(103, 1), (105, 2)]);
        assert_eq!(
            Busy::around(&p.spans, 55),
            Busy {
                w: 55,
                x0: 48,
                x1: 52,
                y0: 1,
                y1: 2
            }
        );
        let mut img = vec![0.0f32; 110 * 4];
        composite_piece(&mut img, &p, true);
        for (i, want) in v[400..436].iter().enumerate() {
            assert!((img[400 + i] - want).abs() < 1e-5, "{i}");
        }
        assert!(decode(&msg, (104, 110), 1).is_err());
        assert!(decode(&msg, (100, 106), 1).is_err());
        assert!(decode(&msg[..30], (100, 110), 1).is_err());
        // With every column busy, pixel 109 travels too; with nothing busy, nothing does.
        let all = Busy { x1: 55, ..busy };
        assert_eq!(
            decode(&encode(&v, all, (100, 110)), (100, 110), 1)
                .unwrap()
                .spans
                .len(),
            3
        );
        let none = Busy { y1: 0, ..busy };
        let empty = encode(&v, none, (100, 110));
        assert!(decode(&empty, (100, 110), 1).unwrap().spans.is_empty());
        // A span across rows makes the rectangle as wide as the image.
        assert_eq!(
            Busy::around(&[(50, 10)], 55),
            Busy {
                x0: 0,
                x1: 55,
                ..busy
            }
        );
    }
}
