//! PackBits run-length encoded volumes (`.rle`): the raw byte stream of a volume (same layout as
//! a `.raw` file, described by flags or a sidecar JSON) compressed with PackBits, in a small
//! container that declares the uncompressed length.
//!
//! Container (all integers little-endian; documented in `docs/formats.md`):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0  | 8 | magic `VOLTRLE\0` (`56 4f 4c 54 52 4c 45 00`) |
//! | 8  | 4 | version, u32 = 1 |
//! | 12 | 8 | uncompressed length in bytes, u64 |
//! | 20 | … | PackBits packets until the end of the file |
//!
//! A packet starts with a header byte `n` read as i8: `0..=127` → the next `n + 1` bytes are
//! literal; `-127..=-1` → the next byte is repeated `1 - n` times; `-128` is a no-op. The packets
//! must decode to exactly the declared length and the file must end there.
//!
//! Decoding is a streaming [`Read`] adapter ([`PackBitsReader`]) that copies literal runs with
//! `copy_from_slice` and repeats with `fill`, and refuses — before writing anything — a packet that
//! would expand past the declared length (a decompression bomb or corruption).

use crate::raw::{StreamKind, resolve_layout};
use crate::{FormatError, OpenOptions, VolumeHeader, VolumeReader, VolumeWriter};
use std::fs::File;
use std::io::{self, BufRead, BufReader, Read, Write};
use std::path::Path;
use voltile_core::Endian;

/// The 8 magic bytes that open an RLE container.
pub const MAGIC: [u8; 8] = *b"VOLTRLE\0";
/// The container version this code reads and writes.
pub const VERSION: u32 = 1;
/// Bytes before the first packet.
pub const HEADER_BYTES: usize = 20;

/// The container header for `uncompressed_len` bytes of data.
pub fn container_header(uncompressed_len: u64) -> [u8; HEADER_BYTES] {
    let mut h = [0u8; HEADER_BYTES];
    h[..8].copy_from_slice(&MAGIC);
    h[8..12].copy_from_slice(&VERSION.to_le_bytes());
    h[12..20].copy_from_slice(&uncompressed_len.to_le_bytes());
    h
}

/// Appends the PackBits encoding of `input` to `out`. Runs of three or more equal bytes become
/// repeat packets (at most 128 bytes each), everything else literal packets of at most 128 bytes.
pub fn packbits_encode(input: &[u8], out: &mut Vec<u8>) {
    let n = input.len();
    let mut lit_start = 0;
    let mut i = 0;
    loop {
        // Find the next run of at least three equal bytes.
        let mut j = i;
        while j + 2 < n && !(input[j] == input[j + 1] && input[j] == input[j + 2]) {
            j += 1;
        }
        if j + 2 >= n {
            break;
        }
        let b = input[j];
        let mut r = 3;
        while j + r < n && input[j + r] == b {
            r += 1;
        }
        flush_literal(&input[lit_start..j], out);
        // Repeat packets of up to 128; a remainder of 1 or 2 starts the next literal.
        let mut left = r;
        while left >= 3 {
            let c = left.min(128);
            out.push((1 - c as i32) as i8 as u8);
            out.push(b);
            left -= c;
        }
        i = j + r - left;
        lit_start = i;
    }
    flush_literal(&input[lit_start..n], out);
}

fn flush_literal(lit: &[u8], out: &mut Vec<u8>) {
    for c in lit.chunks(128) {
        out.push((c.len() - 1) as u8);
        out.extend_from_slice(c);
    }
}

/// Why a PackBits stream could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PackBitsError {
    /// A packet would expand past the declared length.
    Overflow {
        packet_offset: u64,
        declared: u64,
        would_reach: u64,
    },
    /// The input ended before the declared length was produced (or inside a packet).
    Truncated { produced: u64, declared: u64 },
    /// Input bytes remain after the declared length was produced.
    Trailing { declared: u64 },
}

impl std::fmt::Display for PackBitsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PackBitsError::Overflow {
                packet_offset,
                declared,
                would_reach,
            } => write!(
                f,
                "the packet at byte {packet_offset} of the RLE data would expand to {would_reach} bytes, past the \
                 declared {declared} (decompression bomb or corrupt file)"
            ),
            PackBitsError::Truncated { produced, declared } => {
                write!(
                    f,
                    "RLE data ends after decoding {produced} of the declared {declared} bytes (truncated)"
                )
            }
            PackBitsError::Trailing { declared } => {
                write!(
                    f,
                    "RLE data continues after the declared {declared} bytes (trailing data)"
                )
            }
        }
    }
}

impl std::error::Error for PackBitsError {}

impl From<PackBitsError> for io::Error {
    fn from(e: PackBitsError) -> io::Error {
        let kind = match e {
            PackBitsError::Truncated { .. } => io::ErrorKind::UnexpectedEof,
            _ => io::ErrorKind::InvalidData,
        };
        io::Error::new(kind, e)
    }
}

/// Decodes a whole PackBits stream into `out`, which must be exactly its decoded length.
pub fn packbits_decode(input: &[u8], out: &mut [u8]) -> Result<(), PackBitsError> {
    let mut r = PackBitsReader::new(input, out.len() as u64);
    let mut got = 0;
    while got < out.len() {
        got += r.decode(&mut out[got..])?;
    }
    r.check_end()
}

#[derive(Debug, Clone, Copy)]
enum Pending {
    None,
    Literal(usize),
    Repeat(u8, usize),
}

/// A streaming PackBits decoder over a buffered reader, producing exactly `declared` bytes.
pub struct PackBitsReader<R> {
    src: R,
    declared: u64,
    produced: u64,
    /// Input bytes consumed (for messages).
    consumed: u64,
    pending: Pending,
}

impl<R: BufRead> PackBitsReader<R> {
    pub fn new(src: R, declared: u64) -> PackBitsReader<R> {
        PackBitsReader {
            src,
            declared,
            produced: 0,
            consumed: 0,
            pending: Pending::None,
        }
    }

    fn truncated(&self) -> PackBitsError {
        PackBitsError::Truncated {
            produced: self.produced,
            declared: self.declared,
        }
    }

    fn next_byte(&mut self) -> Result<Option<u8>, io::Error> {
        let b = match self.src.fill_buf()?.first() {
            Some(&b) => b,
            None => return Ok(None),
        };
        self.src.consume(1);
        self.consumed += 1;
        Ok(Some(b))
    }

    /// Checks that the input ends exactly where the declared data ends.
    pub fn check_end(&mut self) -> Result<(), PackBitsError> {
        if self.produced < self.declared || !matches!(self.pending, Pending::None) {
            return Err(self.truncated());
        }
        match self.src.fill_buf() {
            Ok([]) => Ok(()),
            _ => Err(PackBitsError::Trailing {
                declared: self.declared,
            }),
        }
    }

    /// Decodes up to `buf.len()` bytes; returns how many (0 only at the clean end of the data).
    fn decode(&mut self, buf: &mut [u8]) -> Result<usize, PackBitsError> {
        self.decode_io(buf).map_err(|e| {
            match e.into_inner().map(|i| i.downcast::<PackBitsError>()) {
                Some(Ok(p)) => *p,
                _ => self.truncated(),
            }
        })
    }

    fn decode_io(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let mut filled = 0;
        while filled < buf.len() {
            match self.pending {
                Pending::Literal(n) => {
                    let avail = self.src.fill_buf()?;
                    if avail.is_empty() {
                        return Err(self.truncated().into());
                    }
                    let k = n.min(avail.len()).min(buf.len() - filled);
                    buf[filled..filled + k].copy_from_slice(&avail[..k]);
                    self.src.consume(k);
                    self.consumed += k as u64;
                    filled += k;
                    self.produced += k as u64;
                    self.pending = if n > k {
                        Pending::Literal(n - k)
                    } else {
                        Pending::None
                    };
                }
                Pending::Repeat(b, n) => {
                    let k = n.min(buf.len() - filled);
                    buf[filled..filled + k].fill(b);
                    filled += k;
                    self.produced += k as u64;
                    self.pending = if n > k {
                        Pending::Repeat(b, n - k)
                    } else {
                        Pending::None
                    };
                }
                Pending::None => {
                    if self.produced == self.declared {
                        if filled == 0 {
                            self.check_end()?;
                        }
                        return Ok(filled);
                    }
                    let at = self.consumed;
                    let Some(h) = self.next_byte()? else {
                        return Err(self.truncated().into());
                    };
                    let h = h as i8;
                    let (count, pending) = match h {
                        0..=127 => {
                            let c = h as usize + 1;
                            (c, Pending::Literal(c))
                        }
                        -128 => continue,
                        _ => {
                            let c = (1 - h as i32) as usize;
                            let Some(b) = self.next_byte()? else {
                                return Err(self.truncated().into());
                            };
                            (c, Pending::Repeat(b, c))
                        }
                    };
                    let reach = self.produced + count as u64;
                    if reach > self.declared {
                        return Err(PackBitsError::Overflow {
                            packet_offset: at,
                            declared: self.declared,
                            would_reach: reach,
                        }
                        .into());
                    }
                    self.pending = pending;
                }
            }
        }
        Ok(filled)
    }
}

impl<R: BufRead> Read for PackBitsReader<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if buf.is_empty() {
            return Ok(0);
        }
        self.decode_io(buf)
    }
}

/// A PackBits encoder in front of a writer. Packets never span two `write` calls, so each call
/// (at most 1 MiB is taken per call) is encoded independently.
pub struct PackBitsWriter<W: Write> {
    inner: W,
    buf: Vec<u8>,
}

impl<W: Write> PackBitsWriter<W> {
    pub fn new(inner: W) -> PackBitsWriter<W> {
        PackBitsWriter {
            inner,
            buf: Vec::new(),
        }
    }
    pub fn into_inner(self) -> W {
        self.inner
    }
}

impl<W: Write> Write for PackBitsWriter<W> {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        let data = &data[..data.len().min(1 << 20)];
        self.buf.clear();
        packbits_encode(data, &mut self.buf);
        self.inner.write_all(&self.buf)?;
        Ok(data.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// Opens an RLE file (layout from flags or sidecar; the container's length must match it).
pub fn open(path: &Path, opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    let layout = resolve_layout(path, opts)?;
    let data = layout.data_bytes(path)?;
    let f = File::open(path).map_err(|e| FormatError::io(path, e))?;
    let mut r = BufReader::with_capacity(crate::raw::READ_BUFFER_BYTES, f);
    let mut head = [0u8; HEADER_BYTES];
    let mut got = 0;
    while got < HEADER_BYTES {
        match r.read(&mut head[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(FormatError::io(path, e)),
        }
    }
    if got < 8 || head[..8] != MAGIC {
        return Err(FormatError::invalid(
            path,
            "not a Voltile RLE file: expected the magic bytes \"VOLTRLE\\0\" at the start",
        ));
    }
    if got < HEADER_BYTES {
        return Err(FormatError::invalid(
            path,
            format!(
                "RLE header is truncated: file has {got} bytes, the header needs {HEADER_BYTES}"
            ),
        ));
    }
    let version = u32::from_le_bytes([head[8], head[9], head[10], head[11]]);
    if version != VERSION {
        return Err(FormatError::invalid(
            path,
            format!("RLE container version {version} is not supported (expected {VERSION})"),
        ));
    }
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&head[12..20]);
    let declared = u64::from_le_bytes(len_bytes);
    let need = layout.header_bytes.saturating_add(data);
    if declared != need {
        return Err(FormatError::invalid(
            path,
            format!(
                "RLE header declares {declared} uncompressed bytes, {} need {need}{}",
                layout.describe(),
                if layout.header_bytes > 0 {
                    format!(" (with {} header bytes)", layout.header_bytes)
                } else {
                    String::new()
                }
            ),
        ));
    }
    layout.stream_reader(
        path,
        Box::new(PackBitsReader::new(r, declared)),
        StreamKind::Rle,
        layout.header_bytes,
        "PackBits RLE",
    )
}

/// Creates an RLE writer (container + PackBits packets, with a sidecar JSON).
pub fn create(
    path: &Path,
    header: &VolumeHeader,
    endian: Endian,
) -> Result<Box<dyn VolumeWriter>, FormatError> {
    crate::raw::create_headerless(path, header, endian, crate::raw::Encoding::Rle)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The worked example of Apple Technical Note TN1023 (PackBits), checked by hand:
    /// FE AA → AA×3; 02 80 00 2A → 3 literals; FD AA → AA×4; 03 80 00 2A 22 → 4 literals;
    /// F7 AA → AA×10.
    const TN1023_PACKED: [u8; 15] = [
        0xFE, 0xAA, 0x02, 0x80, 0x00, 0x2A, 0xFD, 0xAA, 0x03, 0x80, 0x00, 0x2A, 0x22, 0xF7, 0xAA,
    ];
    const TN1023_UNPACKED: [u8; 24] = [
        0xAA, 0xAA, 0xAA, 0x80, 0x00, 0x2A, 0xAA, 0xAA, 0xAA, 0xAA, 0x80, 0x00, 0x2A, 0x22, 0xAA,
        0xAA, 0xAA, 0xAA, 0xAA, 0xAA, 0xAA, 0xAA, 0xAA, 0xAA,
    ];

    #[test]
    fn decode_hand_worked_example() {
        let mut out = [0u8; 24];
        packbits_decode(&TN1023_PACKED, &mut out).unwrap();
        assert_eq!(out, TN1023_UNPACKED);
    }

    #[test]
    fn encode_hand_worked_example() {
        // Our encoder makes the same choices as the example (runs ≥ 3 are repeats).
        let mut out = Vec::new();
        packbits_encode(&TN1023_UNPACKED, &mut out);
        assert_eq!(out, TN1023_PACKED);
    }

    #[test]
    fn encode_limits_and_short_runs() {
        let mut out = Vec::new();
        packbits_encode(&[7u8; 300], &mut out);
        // 128 + 128 + 44
        assert_eq!(out, vec![0x81, 7, 0x81, 7, (1i32 - 44) as i8 as u8, 7]);
        out.clear();
        packbits_encode(&[1, 2, 2, 3], &mut out);
        assert_eq!(out, vec![3, 1, 2, 2, 3]);
        out.clear();
        let lit: Vec<u8> = (0..200).map(|i| i as u8).collect();
        packbits_encode(&lit, &mut out);
        assert_eq!(out.len(), 202);
        assert_eq!(out[0], 127);
        assert_eq!(out[129], 71);
        out.clear();
        packbits_encode(&[], &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn noop_packet_is_skipped() {
        let mut out = [0u8; 3];
        packbits_decode(&[0x80, 0xFE, 5, 0x80], &mut out).unwrap_err();
        packbits_decode(&[0x80, 0xFE, 5], &mut out).unwrap();
        assert_eq!(out, [5, 5, 5]);
    }

    #[test]
    fn bomb_truncation_and_trailing() {
        let mut out = [0u8; 4];
        // Repeat of 128 into a 4-byte buffer is refused, and nothing is written.
        let e = packbits_decode(&[0x81, 9], &mut out).unwrap_err();
        assert!(
            matches!(
                e,
                PackBitsError::Overflow {
                    would_reach: 128,
                    declared: 4,
                    ..
                }
            ),
            "{e:?}"
        );
        assert_eq!(out, [0; 4]);
        assert!(matches!(
            packbits_decode(&[0x03, 1, 2], &mut out),
            Err(PackBitsError::Truncated { .. })
        ));
        assert!(matches!(
            packbits_decode(&[0xFF], &mut out),
            Err(PackBitsError::Truncated { .. })
        ));
        assert!(matches!(
            packbits_decode(&[0xFD, 1, 0], &mut out),
            Err(PackBitsError::Trailing { .. })
        ));
    }

    #[test]
    fn streaming_across_small_reads() {
        let data: Vec<u8> = (0..5000u32)
            .map(|i| if i % 300 < 150 { 4 } else { (i * 7) as u8 })
            .collect();
        let mut enc = Vec::new();
        packbits_encode(&data, &mut enc);
        let mut r = PackBitsReader::new(&enc[..], data.len() as u64);
        let mut out = vec![0u8; data.len()];
        for c in out.chunks_mut(37) {
            r.read_exact(c).unwrap();
        }
        assert_eq!(out, data);
        assert_eq!(r.read(&mut [0u8; 4]).unwrap(), 0);
    }

    proptest::proptest! {
        #[test]
        fn round_trip_any_bytes(runs in proptest::collection::vec((0u8..4, 1usize..300), 0..40), chunk in 1usize..500) {
            // Runs of small alphabets make both long repeats and short literals.
            let data: Vec<u8> = runs.iter().flat_map(|&(b, n)| std::iter::repeat_n(b.wrapping_mul(77), n)).collect();
            let mut enc = Vec::new();
            packbits_encode(&data, &mut enc);
            let mut out = vec![0u8; data.len()];
            packbits_decode(&enc, &mut out).unwrap();
            proptest::prop_assert_eq!(&out, &data);
            // Streaming with arbitrary read sizes gives the same bytes.
            let mut r = PackBitsReader::new(&enc[..], data.len() as u64);
            let mut out2 = vec![0u8; data.len()];
            for c in out2.chunks_mut(chunk) {
                r.read_exact(c).unwrap();
            }
            proptest::prop_assert_eq!(&out2, &data);
        }

        #[test]
        fn garbage_never_panics(input in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..200), len in 0usize..400) {
            let mut out = vec![0u8; len];
            let _ = packbits_decode(&input, &mut out);
        }
    }
}
