//! Sort-last compositing over a [`Fabric`]: every rank holds the premultiplied image of its
//! brick ([`voltile_render::render_brick`]; rank `r` renders brick `r` of a
//! [`voltile_render::KdBricks`] split), and binary swap puts them together in visibility order.
//!
//! Binary swap (Ma et al. 1994; IceT's anchor): in round `r` rank `i` pairs with `i ^ 2^r`,
//! the two ranks whose parts of the volume are the two halves of one kd node. Each keeps half
//! of the pixels it holds (the rank with bit `r` clear the first half) and sends the other
//! half to its partner, then composites the half it kept with what the partner sent, the
//! half of the node in front "over" the other ([`voltile_render::KdBricks::low_in_front`]).
//! After `log2 N` rounds each rank holds `1/N` of the pixels, fully composited, and the
//! display rank (0) gathers them, each rank finishing its own pixels over the background
//! first (RGBA8 travels). Of a half only its spans of non-empty pixels travel, at 16-bit fixed
//! point (a brick covers part of the screen; transparent pixels change nothing under "over"
//! either way; 1/65535 steps are far below the image's 1/255).
//!
//! Every wait is bounded: the rank-ready meeting before compositing ([`ready_together`]),
//! each exchange and the gather name a rank that does not answer in time and end the job
//! (the MPI fabric logs the rank and calls `MPI_Abort`), so a rank that dies or hangs during
//! compositing never hangs the others.

use crate::{Fabric, WallError};
use std::time::Duration;
use voltile_render::{Frame, PremultipliedImage, composite_over, composite_under, finish_into};

/// Bytes of a piece's header: its first pixel and its number of spans, u64 little-endian each.
const HEADER: usize = 16;

/// A premultiplied value as it travels: fixed point, 1/65535 steps (far below the 1/255 of
/// the image).
fn quantize(v: f32) -> u16 {
    (v.clamp(0.0, 1.0) * 65535.0 + 0.5) as u16
}

/// What travels of `rgba` (four values per pixel, pixels `first..` of the image): the spans of
/// pixels with anything in them (at 16-bit fixed point; transparent pixels change nothing
/// under "over" either way) as a message: header, `(start − first, length)` per span as u32
/// pairs, then the spans' values as u16.
fn encode(rgba: &[f32], first: usize) -> Vec<u8> {
    let n = rgba.len() / 4;
    let q: Vec<u16> = rgba.iter().map(|&v| quantize(v)).collect();
    let busy = |i: usize| q[i * 4..i * 4 + 4].iter().any(|&v| v != 0);
    let mut spans: Vec<(u32, u32)> = Vec::new();
    let mut i = 0;
    while i < n {
        if !busy(i) {
            i += 1;
            continue;
        }
        let start = i;
        while i < n && busy(i) {
            i += 1;
        }
        spans.push((start as u32, (i - start) as u32));
    }
    let total: usize = spans.iter().map(|s| s.1 as usize).sum();
    let mut out = Vec::with_capacity(HEADER + spans.len() * 8 + total * 8);
    out.extend_from_slice(&(first as u64).to_le_bytes());
    out.extend_from_slice(&(spans.len() as u64).to_le_bytes());
    for (start, len) in &spans {
        out.extend_from_slice(&start.to_le_bytes());
        out.extend_from_slice(&len.to_le_bytes());
    }
    for &(start, len) in &spans {
        let (a, b) = (start as usize * 4, (start + len) as usize * 4);
        out.extend_from_slice(bytemuck::cast_slice(&q[a..b]));
    }
    out
}

/// A piece from [`encode`]: its spans (first pixel in the image, length) and their values,
/// checked to lie in the pixels `range` of an image (a peer's message is data, not trusted).
struct Piece {
    spans: Vec<(usize, usize)>,
    values: Vec<u16>,
}

fn decode(msg: &[u8], range: (usize, usize), from: usize) -> Result<Piece, WallError> {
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
        values: bytemuck::pod_collect_to_vec(body),
    })
}

/// Composites a piece into `image` (premultiplied RGBA f32, the whole image's pixels): the
/// piece in front ("over") when `piece_in_front`, else behind.
fn composite_piece(image: &mut [f32], piece: &Piece, piece_in_front: bool) {
    let scale = 1.0 / 65535.0;
    let mut at = 0;
    let mut theirs = [0.0f32; 64];
    for &(start, len) in &piece.spans {
        // In blocks of 16 pixels through a small buffer of floats.
        let mut done = 0;
        while done < len {
            let k = (len - done).min(16);
            let src = &piece.values[(at + done) * 4..(at + done + k) * 4];
            for (t, &q) in theirs.iter_mut().zip(src) {
                *t = q as f32 * scale;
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

/// The bytes of one rank's part of a binary swap, for the timings.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SwapStats {
    /// Bytes this rank sent (exchanges and its gathered piece).
    pub bytes_sent: u64,
}

/// Binary swap of this rank's brick image (see the module notes); on rank 0 the whole
/// composited frame, each pixel put over the straight RGBA `background` (every rank finishes
/// its own piece, and the pieces travel to rank 0 as RGBA8), `None` on the others.
/// `low_in_front[r]`: at round `r`, whether the half of this rank's node with bit `r` of the
/// rank clear lies in front ([`voltile_render::KdBricks::low_in_front`] of this rank's
/// brick). The job's size must be `2^low_in_front.len()`, every image of the same size. A
/// wait in round `r` lasts at most `(r + 1)·timeout` (the gather's `(rounds + 1)·timeout`), so
/// that of the ranks waiting, the partner of the rank that stopped is the first to say so.
pub fn binary_swap(
    fabric: &dyn Fabric,
    image: PremultipliedImage,
    low_in_front: &[bool],
    background: [f32; 4],
    timeout: Duration,
) -> Result<(Option<Frame>, SwapStats), WallError> {
    let (rank, size) = (fabric.rank(), fabric.size());
    let (w, h) = (image.width, image.height);
    let (image, (lo, hi), mut stats) = swap_rounds(fabric, image, low_in_front, timeout)?;
    // This rank's piece, finished: RGBA8 of the pixels lo..hi.
    let gather_wait = timeout * (low_in_front.len() as u32 + 1);
    if rank != 0 {
        let mut piece = vec![0u8; (hi - lo) * 4];
        finish_into(&image.rgba[lo * 4..hi * 4], background, &mut piece);
        stats.bytes_sent += piece.len() as u64;
        fabric.send(0, &piece, gather_wait)?;
        return Ok((None, stats));
    }
    let mut out = Frame::new(w, h);
    finish_into(
        &image.rgba[lo * 4..hi * 4],
        background,
        &mut out.pixels[lo * 4..hi * 4],
    );
    let npx = w as usize * h as usize;
    for from in 1..size {
        let got = fabric.receive(from, gather_wait)?;
        let (a, b) = final_range(from, low_in_front.len(), npx);
        if got.len() != (b - a) * 4 {
            return Err(WallError::Fabric(format!(
                "rank {from} sent {} bytes for its {} pixels",
                got.len(),
                b - a
            )));
        }
        out.pixels[a * 4..b * 4].copy_from_slice(&got);
    }
    Ok((Some(out), stats))
}

/// The rounds of binary swap: this rank's image, composited in the pixels it holds at the
/// end (the range returned; elsewhere what was left of it), and the bytes it sent.
fn swap_rounds(
    fabric: &dyn Fabric,
    mut image: PremultipliedImage,
    low_in_front: &[bool],
    timeout: Duration,
) -> Result<(PremultipliedImage, (usize, usize), SwapStats), WallError> {
    let (rank, size) = (fabric.rank(), fabric.size());
    if size != 1 << low_in_front.len() {
        return Err(WallError::Fabric(format!(
            "binary swap of {} rounds needs {} ranks, the job has {size}",
            low_in_front.len(),
            1usize << low_in_front.len()
        )));
    }
    let mut stats = SwapStats::default();
    let npx = image.width as usize * image.height as usize;
    let (mut lo, mut hi) = (0usize, npx);
    for (r, &low_front) in low_in_front.iter().enumerate() {
        let bit = 1 << r;
        let partner = rank ^ bit;
        let mid = lo + (hi - lo) / 2;
        let low = rank & bit == 0;
        let (keep, give) = if low {
            ((lo, mid), (mid, hi))
        } else {
            ((mid, hi), (lo, mid))
        };
        let msg = encode(&image.rgba[give.0 * 4..give.1 * 4], give.0);
        stats.bytes_sent += msg.len() as u64;
        // Later rounds wait longer: the partner of a rank that stopped names it first (its
        // wait ends first), before the ranks waiting on that partner would blame it.
        let got = fabric.exchange(partner, &msg, timeout * (r as u32 + 1))?;
        let piece = decode(&got, keep, partner)?;
        // This rank's half of the node is in front when it is the low half and the low half
        // is in front, or the high half and the high half is.
        composite_piece(&mut image.rgba, &piece, low != low_front);
        (lo, hi) = keep;
    }
    Ok((image, (lo, hi), stats))
}

/// The pixels rank `rank` holds after `rounds` rounds of binary swap of `npx` pixels.
fn final_range(rank: usize, rounds: usize, npx: usize) -> (usize, usize) {
    let (mut lo, mut hi) = (0, npx);
    for r in 0..rounds {
        let mid = lo + (hi - lo) / 2;
        (lo, hi) = if rank & (1 << r) == 0 {
            (lo, mid)
        } else {
            (mid, hi)
        };
    }
    (lo, hi)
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
            peer: usize,
            bytes: &[u8],
            timeout: Duration,
        ) -> Result<Vec<u8>, WallError> {
            self.send(peer, bytes, timeout)?;
            self.receive(peer, timeout)
        }
    }

    /// A brick image: something in a band of rows and columns that depends on the rank
    /// (bricks cover parts of the screen), premultiplied (each colour ≤ its alpha).
    fn image(rank: usize, w: u32, h: u32) -> PremultipliedImage {
        let mut img = PremultipliedImage::new(w, h);
        for y in 0..h as usize {
            for x in 0..w as usize {
                if (x + 3 * rank) % 11 < 7 && y >= rank % 3 && y < h as usize - rank % 2 {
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

    /// Binary swap over a job of 1, 2, 4 and 8 threads equals compositing every image one by
    /// one in the visibility order (brute force), for several choices of which half is in
    /// front at each node: each rank's final piece within float rounding (only the
    /// association of "over" differs), the frame gathered on rank 0 within one level.
    #[test]
    fn binary_swap_equals_compositing_in_visibility_order() {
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
                let lf = |rank: usize| -> Vec<bool> {
                    (0..rounds).map(|r| front_low(rank, r)).collect()
                };
                let ranks = job(n);
                let pieces: Vec<_> = std::thread::scope(|s| {
                    let hs: Vec<_> = ranks
                        .iter()
                        .map(|f| {
                            s.spawn(move || swap_rounds(f, image(f.rank, w, h), &lf(f.rank), t))
                        })
                        .collect();
                    hs.into_iter().map(|h| h.join().unwrap().unwrap()).collect()
                });
                for (rank, (img, (lo, hi), _)) in pieces.iter().enumerate() {
                    assert_eq!((*lo, *hi), final_range(rank, rounds, (w * h) as usize));
                    let worst = img.rgba[lo * 4..hi * 4]
                        .iter()
                        .zip(&truth.rgba[lo * 4..hi * 4])
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0f32, f32::max);
                    // The pieces travel at 16 bits: within a few steps of 1/65535.
                    assert!(
                        worst < 1e-4,
                        "{n} ranks, pattern {pattern:x}, rank {rank}: {worst}"
                    );
                }
                let ranks = job(n);
                let frames: Vec<Option<Frame>> = std::thread::scope(|s| {
                    let hs: Vec<_> = ranks
                        .iter()
                        .map(|f| {
                            s.spawn(move || binary_swap(f, image(f.rank, w, h), &lf(f.rank), BG, t))
                        })
                        .collect();
                    hs.into_iter()
                        .map(|h| h.join().unwrap().unwrap().0)
                        .collect()
                });
                assert!(frames.iter().skip(1).all(Option::is_none));
                let got = frames[0].as_ref().unwrap();
                let want = truth.finish(BG);
                let off = got
                    .pixels
                    .iter()
                    .zip(&want.pixels)
                    .map(|(a, b)| a.abs_diff(*b))
                    .max()
                    .unwrap();
                assert!(off <= 1, "{n} ranks, pattern {pattern:x}: {off}");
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
        let ranks = job(4);
        let t = Duration::from_millis(300);
        let errs: Vec<String> = std::thread::scope(|s| {
            let handles: Vec<_> = ranks
                .iter()
                .filter(|f| f.rank != 3)
                .map(|f| {
                    s.spawn(move || {
                        binary_swap(f, image(f.rank, 8, 4), &[true, false], BG, t)
                            .map(|_| ())
                            .unwrap_err()
                            .to_string()
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        // Rank 2 waited for rank 3 in round 0; ranks 0 and 1 then waited for rank 2.
        assert!(
            errs[2].contains("rank 2: rank 3 did not answer within 0.3 s"),
            "{errs:?}"
        );
        assert!(errs[0].contains("rank 0: rank 1") || errs[0].contains("rank 0: rank 2"));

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

    /// Pieces: only the spans of non-empty pixels travel, at 16 bits, and a piece outside
    /// its range is refused.
    #[test]
    fn pieces_carry_the_busy_spans_and_are_checked() {
        let mut v = vec![0.0f32; 40];
        v[13] = 0.5; // pixel 3
        v[22] = 0.25; // pixel 5
        v[24] = 1.0; // pixel 6
        let msg = encode(&v, 100);
        assert_eq!(msg.len(), HEADER + 2 * 8 + 3 * 8);
        let p = decode(&msg, (100, 110), 1).unwrap();
        assert_eq!(p.spans, vec![(103, 1), (105, 2)]);
        let mut img = vec![0.0f32; 110 * 4];
        composite_piece(&mut img, &p, true);
        for (i, want) in v.iter().enumerate() {
            assert!((img[400 + i] - want).abs() < 1e-5, "{i}");
        }
        assert!(decode(&msg, (104, 110), 1).is_err());
        assert!(decode(&msg, (100, 106), 1).is_err());
        assert!(decode(&msg[..30], (100, 110), 1).is_err());
        let empty = encode(&[0.0; 8], 5);
        assert!(decode(&empty, (5, 7), 1).unwrap().spans.is_empty());
    }
}
