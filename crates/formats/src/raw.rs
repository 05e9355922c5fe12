//! Headerless raw volumes (`.raw`, `.bin`, `.dat`, `.vol`) and gzip-compressed raw (`.gz`), plus
//! the streaming machinery every byte-stream format of this crate shares (RLE and NRRD use it too).
//!
//! A raw file is the dense z,y,x-ordered samples of one or more time steps, optionally after a
//! fixed number of header bytes to skip. Its layout (dims, voxel type, byte order, spacing, header
//! bytes, time steps) comes from [`OpenOptions`] or from a sidecar JSON next to the file
//! (`volume.raw.json`, see [`Sidecar`]); flags win over the sidecar. Writers publish the sidecar
//! beside the data so that what Voltile writes, it can read back without flags.
//!
//! Reading streams: a plain raw file is read with `read_exact` straight into the caller's slab and
//! byte-swapped in place only when the file's byte order is not the machine's. A gzip file is
//! streamed through a [`MultiGzDecoder`] over a 1 MiB buffered reader, on a decode-ahead thread
//! (bounded to a few 4 MiB chunks) so that decompression overlaps the caller's work. Sizes are
//! checked in both directions: a raw file whose length is not exactly `header_bytes + data` is
//! refused at open time, and a compressed stream that ends early or continues past the declared
//! data is an error when it is detected (at the end of the stream).
//!
//! Writing streams too (`StreamWriter`): slices go through an optional byte swap and an
//! encoder (none, gzip or PackBits) into a temporary file in the destination directory, renamed
//! into place on `finish` (`AtomicFile`); dropping an unfinished writer removes the temporary.

use crate::{FormatError, OpenOptions, VolumeHeader, VolumeReader, VolumeWriter};
use flate2::Compression;
use flate2::bufread::MultiGzDecoder;
use flate2::write::GzEncoder;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use voltile_core::{Dims, Endian, Spacing, VoxelType};

/// Buffer size for reading compressed streams.
pub(crate) const READ_BUFFER_BYTES: usize = 1 << 20;
/// Buffer size for writing files.
pub(crate) const WRITE_BUFFER_BYTES: usize = 1 << 20;
/// Gzip level used for `.gz` and gzip-encoded NRRD output. Measured here on 512×512×128 u8
/// fields: level 3 compresses smooth data 2.5× faster than level 6 for a ratio 0.16 vs 0.14, and
/// noisy data equally fast and small; level 1 loses too much ratio on noisy data (0.91).
pub const GZIP_LEVEL: u32 = 3;
/// Most slices a writer byte-swaps at a time (bounds its scratch buffer).
const SWAP_CHUNK_BYTES: usize = 1 << 20;

/// The sidecar JSON that describes a headerless file, stored as `<file>.json`
/// (e.g. `{"dims":[512,512,256],"dtype":"u16","endian":"big","spacing":[1,1,2],"header_bytes":0}`).
/// Every field is optional; `time_steps` (default 1) and `time_step_seconds` describe a file that
/// holds several time steps one after the other.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Sidecar {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dims: Option<[u64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dtype: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub endian: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spacing: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub header_bytes: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_steps: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_step_seconds: Option<f64>,
}

/// The sidecar path for a data file: `<file>.json`.
pub fn sidecar_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".json");
    PathBuf::from(s)
}

/// Reads the sidecar of `path` if there is one: `<file>.json`, or for `x.raw.gz` also
/// `x.raw.json`.
pub fn read_sidecar(path: &Path) -> Result<Option<(PathBuf, Sidecar)>, FormatError> {
    let mut candidates = vec![sidecar_path(path)];
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase());
    if let Some(n) = &name
        && (n.ends_with(".gz") || n.ends_with(".rle"))
    {
        candidates.push(sidecar_path(&path.with_extension("")));
    }
    for c in candidates {
        if !c.is_file() {
            continue;
        }
        let text = std::fs::read_to_string(&c).map_err(|e| FormatError::io(&c, e))?;
        let sc: Sidecar = serde_json::from_str(&text).map_err(|e| {
            FormatError::invalid(&c, format!("not a valid sidecar JSON ({e}); expected e.g. {{\"dims\":[512,512,256],\"dtype\":\"u16\",\"endian\":\"little\"}}"))
        })?;
        return Ok(Some((c, sc)));
    }
    Ok(None)
}

/// The full description of a headerless byte stream.
#[derive(Debug, Clone, PartialEq)]
pub struct RawLayout {
    pub dims: Dims,
    pub voxel_type: VoxelType,
    pub endian: Endian,
    pub spacing: Spacing,
    /// Bytes before the samples (in the decoded stream for gzip and RLE).
    pub header_bytes: u64,
    pub time_steps: u64,
    pub time_step_seconds: Option<f64>,
    /// Bytes after the samples are ignored with a warning instead of refused
    /// ([`OpenOptions::allow_trailing`]).
    pub allow_trailing: bool,
}

impl RawLayout {
    /// Bytes of samples (all time steps), or an error naming `path` on overflow.
    pub fn data_bytes(&self, path: &Path) -> Result<u64, FormatError> {
        checked_data_bytes(self.dims, self.voxel_type, self.time_steps).ok_or_else(|| {
            FormatError::invalid(
                path,
                format!("dims {} × {} steps overflow", self.dims, self.time_steps),
            )
        })
    }

    /// `dims 256×256×256 u8` (plus `× 3 steps` when there are several).
    pub fn describe(&self) -> String {
        describe_data(self.dims, self.voxel_type, self.time_steps)
    }

    /// A streamed reader of the samples of this layout from `src`: skips `skip` leading bytes of
    /// the stream, and names the source `<path> (<encoding> <type> <endian>-endian)`.
    pub(crate) fn stream_reader(
        &self,
        path: &Path,
        src: Box<dyn Read + Send>,
        kind: StreamKind,
        skip: u64,
        encoding: &str,
    ) -> Result<Box<dyn VolumeReader>, FormatError> {
        let mut stream = SampleStream::new(
            path,
            src,
            kind,
            self.voxel_type,
            self.endian,
            self.data_bytes(path)?,
            self.describe(),
        )
        .allow_trailing(self.allow_trailing);
        stream.skip(skip)?;
        let source = format!(
            "{} ({encoding} {} {}-endian)",
            path.display(),
            self.voxel_type,
            endian_name(self.endian)
        );
        Ok(Box::new(StreamReader::new(self.header(source), stream)))
    }

    pub(crate) fn header(&self, source: String) -> VolumeHeader {
        VolumeHeader {
            dims: self.dims,
            voxel_type: self.voxel_type,
            spacing: self.spacing,
            time_steps: self.time_steps,
            time_step_seconds: self.time_step_seconds,
            source,
            space: Default::default(),
        }
    }
}

pub(crate) fn checked_data_bytes(dims: Dims, vt: VoxelType, steps: u64) -> Option<u64> {
    dims.checked_voxels()?
        .checked_mul(vt.size_bytes() as u64)?
        .checked_mul(steps)
}

pub(crate) fn describe_data(dims: Dims, vt: VoxelType, steps: u64) -> String {
    if steps == 1 {
        format!("dims {dims} {vt}")
    } else {
        format!("dims {dims} {vt} × {steps} steps")
    }
}

pub(crate) fn endian_name(e: Endian) -> &'static str {
    match e {
        Endian::Little => "little",
        Endian::Big => "big",
    }
}

/// Merges the flags in `opts` with the sidecar of `path` (flags win) into a layout.
pub fn resolve_layout(path: &Path, opts: &OpenOptions) -> Result<RawLayout, FormatError> {
    let sidecar = read_sidecar(path)?;
    let (sc_path, sc) = match &sidecar {
        Some((p, s)) => (Some(p.as_path()), s.clone()),
        None => (None, Sidecar::default()),
    };
    let bad_sc = |msg: String| match sc_path {
        Some(p) => FormatError::invalid(p, msg),
        None => FormatError::invalid(path, msg),
    };
    let dims = match (opts.dims, sc.dims) {
        (Some(d), _) => d,
        (None, Some(a)) => Dims::from_array(a),
        (None, None) => {
            return Err(FormatError::invalid(
                path,
                format!(
                    "headerless data needs dims and a voxel type: give them as options \
                     (e.g. --dims 512x512x256 --dtype u16) or in a sidecar {}",
                    sidecar_path(path).display()
                ),
            ));
        }
    };
    if dims.is_empty() || dims.checked_voxels().is_none() {
        return Err(bad_sc(format!(
            "dims {dims}: every size must be at least 1 and the product must fit"
        )));
    }
    let voxel_type = match (opts.voxel_type, &sc.dtype) {
        (Some(t), _) => t,
        (None, Some(s)) => s
            .parse::<VoxelType>()
            .map_err(|e| bad_sc(format!("field \"dtype\": {e}")))?,
        (None, None) => {
            return Err(FormatError::invalid(
                path,
                format!(
                    "headerless data needs a voxel type (u8 i8 u16 i16 u32 i32 f32 f64): give it as \
                     an option or as \"dtype\" in {}",
                    sidecar_path(path).display()
                ),
            ));
        }
    };
    let endian = match (opts.endian, &sc.endian) {
        (Some(e), _) => e,
        (None, Some(s)) => s
            .parse::<Endian>()
            .map_err(|e| bad_sc(format!("field \"endian\": {e}")))?,
        (None, None) => Endian::Little,
    };
    let spacing = match (opts.spacing, sc.spacing) {
        (Some(s), _) => s,
        (None, Some(a)) => Spacing::from_array(a),
        (None, None) => Spacing::default(),
    };
    if !spacing.is_valid() {
        return Err(bad_sc(format!(
            "spacing {spacing}: values must be positive and finite"
        )));
    }
    let header_bytes = if opts.header_bytes != 0 {
        opts.header_bytes
    } else {
        sc.header_bytes.unwrap_or(0)
    };
    let time_steps = sc.time_steps.unwrap_or(1);
    if time_steps == 0 {
        return Err(bad_sc("field \"time_steps\": must be at least 1".into()));
    }
    let time_step_seconds = opts.time_step_seconds.or(sc.time_step_seconds);
    let layout = RawLayout {
        dims,
        voxel_type,
        endian,
        spacing,
        header_bytes,
        time_steps,
        time_step_seconds,
        allow_trailing: opts.allow_trailing,
    };
    layout.data_bytes(path)?;
    Ok(layout)
}

/// Reverses the byte order of every `size`-byte sample of `b` in place.
pub(crate) fn swap_in_place(b: &mut [u8], size: usize) {
    match size {
        2 => match bytemuck::try_cast_slice_mut::<u8, u16>(b) {
            Ok(s) => s.iter_mut().for_each(|v| *v = v.swap_bytes()),
            Err(_) => b.chunks_exact_mut(2).for_each(|c| c.reverse()),
        },
        4 => match bytemuck::try_cast_slice_mut::<u8, u32>(b) {
            Ok(s) => s.iter_mut().for_each(|v| *v = v.swap_bytes()),
            Err(_) => b.chunks_exact_mut(4).for_each(|c| c.reverse()),
        },
        8 => match bytemuck::try_cast_slice_mut::<u8, u64>(b) {
            Ok(s) => s.iter_mut().for_each(|v| *v = v.swap_bytes()),
            Err(_) => b.chunks_exact_mut(8).for_each(|c| c.reverse()),
        },
        _ => {}
    }
}

/// Which kind of byte stream a [`SampleStream`] reads, for error messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum StreamKind {
    /// Uncompressed bytes of a file whose size was checked at open time.
    Plain,
    Gzip,
    Rle,
}

impl StreamKind {
    fn what(self) -> &'static str {
        match self {
            StreamKind::Plain => "file",
            StreamKind::Gzip => "decompressed gzip data",
            StreamKind::Rle => "decoded RLE data",
        }
    }
}

/// Reads exactly the declared number of sample bytes from a byte stream, converting them to
/// native byte order, and checks (for decoded streams) that nothing follows them.
pub(crate) struct SampleStream {
    path: PathBuf,
    src: Box<dyn Read + Send>,
    kind: StreamKind,
    /// Sample size when the stream must be byte-swapped, else 0.
    swap_size: usize,
    total: u64,
    done: u64,
    need: String,
    allow_trailing: bool,
}

impl SampleStream {
    /// `need` describes the expected data for messages (`dims 256×256×256 u8`).
    pub(crate) fn new(
        path: &Path,
        src: Box<dyn Read + Send>,
        kind: StreamKind,
        vt: VoxelType,
        file_endian: Endian,
        total: u64,
        need: String,
    ) -> SampleStream {
        let swap_size = if file_endian == Endian::native() || vt.size_bytes() == 1 {
            0
        } else {
            vt.size_bytes()
        };
        SampleStream {
            path: path.to_path_buf(),
            src,
            kind,
            swap_size,
            total,
            done: 0,
            need,
            allow_trailing: false,
        }
    }

    /// Whether a decoded stream may continue past the declared data (then the rest is not
    /// read, and a warning says so) instead of that being an error.
    pub(crate) fn allow_trailing(mut self, allow: bool) -> SampleStream {
        self.allow_trailing = allow;
        self
    }

    fn stream_error(&self, at: u64, e: io::Error) -> FormatError {
        match self.kind {
            StreamKind::Plain => FormatError::io(&self.path, e),
            _ => FormatError::invalid(
                &self.path,
                format!(
                    "{} is corrupt after {at} of the {} bytes {} need: {e}",
                    self.kind.what(),
                    self.total,
                    self.need
                ),
            ),
        }
    }

    /// Fills `buf` from the source; an early end is an error saying how much was there.
    fn fill(&mut self, buf: &mut [u8], counted: bool) -> Result<(), FormatError> {
        let mut got = 0;
        while got < buf.len() {
            match self.src.read(&mut buf[got..]) {
                Ok(0) => {
                    let at = if counted {
                        self.done + got as u64
                    } else {
                        got as u64
                    };
                    return Err(FormatError::invalid(
                        &self.path,
                        if counted {
                            format!(
                                "{} ends after {at} bytes, {} need {}",
                                self.kind.what(),
                                self.need,
                                self.total
                            )
                        } else {
                            format!(
                                "{} ends inside the {}-byte header to skip",
                                self.kind.what(),
                                buf.len()
                            )
                        },
                    ));
                }
                Ok(n) => got += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.stream_error(self.done + got as u64, e)),
            }
        }
        Ok(())
    }

    /// Discards `n` bytes of the stream (a header inside a decoded stream).
    pub(crate) fn skip(&mut self, n: u64) -> Result<(), FormatError> {
        let mut buf = vec![0u8; n.min(1 << 16) as usize];
        let mut left = n;
        while left > 0 {
            let k = left.min(buf.len() as u64) as usize;
            self.fill(&mut buf[..k], false)?;
            left -= k as u64;
        }
        Ok(())
    }

    /// Reads and drops the next `n` sample bytes (they count towards the declared total).
    pub(crate) fn discard(&mut self, n: u64) -> Result<(), FormatError> {
        let mut buf = [0u8; 4096];
        let mut left = n;
        while left > 0 {
            let k = left.min(buf.len() as u64) as usize;
            self.read(&mut buf[..k])?;
            left -= k as u64;
        }
        Ok(())
    }

    /// Reads the next `out.len()` sample bytes in native byte order.
    pub(crate) fn read(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        let n = out.len() as u64;
        if self.done + n > self.total {
            return Err(FormatError::Usage(format!(
                "{}: read past the end of the data ({} + {n} of {} bytes)",
                self.path.display(),
                self.done,
                self.total
            )));
        }
        self.fill(out, true)?;
        if self.swap_size != 0 {
            swap_in_place(out, self.swap_size);
        }
        self.done += n;
        if self.done == self.total && self.kind != StreamKind::Plain {
            self.check_end()?;
        }
        Ok(())
    }

    /// After the last sample: a decoded stream must end here.
    fn check_end(&mut self) -> Result<(), FormatError> {
        let mut probe = [0u8; 64];
        loop {
            match self.src.read(&mut probe) {
                Ok(0) => return Ok(()),
                Ok(_) if self.allow_trailing => {
                    tracing::warn!(
                        path = %self.path.display(),
                        "{} continues past the {} bytes {} need; the rest is ignored (allow_trailing)",
                        self.kind.what(),
                        self.total,
                        self.need
                    );
                    return Ok(());
                }
                Ok(_) => {
                    return Err(FormatError::invalid(
                        &self.path,
                        format!(
                            "{} continues past the {} bytes {} need (trailing data; \
                             allow_trailing accepts it)",
                            self.kind.what(),
                            self.total,
                            self.need
                        ),
                    ));
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.stream_error(self.total, e)),
            }
        }
    }
}

/// A reader that hands out the samples of one [`SampleStream`].
pub(crate) struct StreamReader {
    header: VolumeHeader,
    stream: SampleStream,
}

impl StreamReader {
    pub(crate) fn new(header: VolumeHeader, stream: SampleStream) -> StreamReader {
        StreamReader { header, stream }
    }
}

pub(crate) fn check_whole_slices(header: &VolumeHeader, len: usize) -> Result<(), FormatError> {
    let sb = header.slice_bytes();
    if sb == 0 || !len.is_multiple_of(sb) {
        return Err(FormatError::Usage(format!(
            "{}: a read or write of {len} bytes is not a whole number of {sb}-byte slices",
            header.source
        )));
    }
    Ok(())
}

impl VolumeReader for StreamReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        check_whole_slices(&self.header, out.len())?;
        self.stream.read(out)
    }
}

fn open_file(path: &Path) -> Result<(File, u64), FormatError> {
    let f = File::open(path).map_err(|e| FormatError::io(path, e))?;
    let meta = f.metadata().map_err(|e| FormatError::io(path, e))?;
    if meta.is_dir() {
        return Err(FormatError::invalid(
            path,
            "is a directory, expected a file",
        ));
    }
    Ok((f, meta.len()))
}

/// Checks that a plain file holds exactly `offset + data` bytes (or more, with
/// `allow_trailing`: then a warning names the extra bytes).
pub(crate) fn check_plain_size(
    path: &Path,
    file_len: u64,
    offset: u64,
    data: u64,
    need: &str,
    allow_trailing: bool,
) -> Result<(), FormatError> {
    let want = offset.saturating_add(data);
    if file_len == want {
        return Ok(());
    }
    if file_len > want && allow_trailing {
        tracing::warn!(
            path = %path.display(),
            "file has {file_len} bytes, {need} need {want}: the last {} bytes are ignored (allow_trailing)",
            file_len - want
        );
        return Ok(());
    }
    let header = if offset > 0 {
        format!(" after {offset} header bytes")
    } else {
        String::new()
    };
    let (diff, which) = if file_len < want {
        (want - file_len, "short")
    } else {
        (file_len - want, "too many; allow_trailing accepts them")
    };
    Err(FormatError::invalid(
        path,
        format!(
            "file has {file_len} bytes, {need} need {data}{header} (total {want}; {diff} bytes {which})"
        ),
    ))
}

/// Opens a plain raw file.
pub fn open(path: &Path, opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    let layout = resolve_layout(path, opts)?;
    let data = layout.data_bytes(path)?;
    let (mut f, len) = open_file(path)?;
    check_plain_size(
        path,
        len,
        layout.header_bytes,
        data,
        &layout.describe(),
        layout.allow_trailing,
    )?;
    f.seek(SeekFrom::Start(layout.header_bytes))
        .map_err(|e| FormatError::io(path, e))?;
    tracing::debug!(path = %path.display(), dims = %layout.dims, "opened raw file");
    layout.stream_reader(path, Box::new(f), StreamKind::Plain, 0, "raw")
}

/// A streaming gzip decoder (all members) over a buffered reader positioned at the first member.
pub(crate) fn gzip_source<R: BufRead + Send + 'static>(r: R) -> Box<dyn Read + Send> {
    prefetch(Box::new(MultiGzDecoder::new(r)))
}

/// Bytes a decode-ahead thread produces per chunk.
const PREFETCH_CHUNK_BYTES: usize = 4 << 20;
/// Chunks a decode-ahead thread may hold ready (memory: this many + 2 chunks at most).
const PREFETCH_DEPTH: usize = 2;

/// Runs a decoder (gzip, PackBits) on its own thread, a few chunks ahead of the consumer, so that
/// decompression overlaps whatever the caller does with each slab (statistics, chunk encoding).
/// Bytes and errors arrive in stream order; dropping the returned reader stops the thread at its
/// next chunk. Decodes inline on a single-core machine or if no thread can be started.
pub(crate) fn prefetch(src: Box<dyn Read + Send>) -> Box<dyn Read + Send> {
    use std::sync::mpsc;
    if std::thread::available_parallelism().map_or(1, |n| n.get()) < 2 {
        return src; // nothing to overlap with
    }
    let (tx, rx) = mpsc::sync_channel::<io::Result<Vec<u8>>>(PREFETCH_DEPTH);
    let (recycle_tx, recycle_rx) = mpsc::channel::<Vec<u8>>();
    let slot = std::sync::Arc::new(std::sync::Mutex::new(Some(src)));
    let thread_slot = slot.clone();
    let spawned = std::thread::Builder::new()
        .name("voltile-decode".into())
        .spawn(move || {
            let Some(mut src) = thread_slot.lock().ok().and_then(|mut g| g.take()) else {
                return;
            };
            loop {
                let mut buf = recycle_rx.try_recv().unwrap_or_default();
                buf.resize(PREFETCH_CHUNK_BYTES, 0);
                let mut got = 0;
                let mut failure = None;
                while got < buf.len() {
                    match src.read(&mut buf[got..]) {
                        Ok(0) => break,
                        Ok(n) => got += n,
                        Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                        Err(e) => {
                            failure = Some(e);
                            break;
                        }
                    }
                }
                buf.truncate(got);
                let end = got == 0 && failure.is_none();
                if got > 0 && tx.send(Ok(buf)).is_err() {
                    return;
                }
                if let Some(e) = failure {
                    let _ = tx.send(Err(e));
                    return;
                }
                if end {
                    let _ = tx.send(Ok(Vec::new()));
                    return;
                }
            }
        });
    if spawned.is_err() {
        tracing::debug!("no decode-ahead thread; decoding inline");
        if let Some(src) = slot.lock().ok().and_then(|mut g| g.take()) {
            return src;
        }
    }
    Box::new(Prefetched {
        rx,
        recycle: recycle_tx,
        cur: Vec::new(),
        pos: 0,
        done: false,
    })
}

struct Prefetched {
    rx: std::sync::mpsc::Receiver<io::Result<Vec<u8>>>,
    recycle: std::sync::mpsc::Sender<Vec<u8>>,
    cur: Vec<u8>,
    pos: usize,
    done: bool,
}

impl Read for Prefetched {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        if out.is_empty() {
            return Ok(0);
        }
        while self.pos == self.cur.len() {
            if self.done {
                return Ok(0);
            }
            match self.rx.recv() {
                Ok(Ok(chunk)) if chunk.is_empty() => self.done = true,
                Ok(Ok(chunk)) => {
                    let old = std::mem::replace(&mut self.cur, chunk);
                    let _ = self.recycle.send(old);
                    self.pos = 0;
                }
                Ok(Err(e)) => {
                    self.done = true;
                    return Err(e);
                }
                Err(_) => {
                    self.done = true;
                    return Err(io::Error::other("the decoding thread stopped unexpectedly"));
                }
            }
        }
        let n = out.len().min(self.cur.len() - self.pos);
        out[..n].copy_from_slice(&self.cur[self.pos..self.pos + n]);
        self.pos += n;
        Ok(n)
    }
}

/// Checks the gzip magic at the reader's position without consuming it.
pub(crate) fn check_gzip_magic<R: BufRead>(path: &Path, r: &mut R) -> Result<(), FormatError> {
    let head = r.fill_buf().map_err(|e| FormatError::io(path, e))?;
    if head.len() < 2 || head[0] != 0x1f || head[1] != 0x8b {
        let found: Vec<String> = head.iter().take(2).map(|b| format!("{b:02x}")).collect();
        return Err(FormatError::invalid(
            path,
            format!(
                "not gzip data: expected magic bytes 1f 8b, found {}",
                if found.is_empty() {
                    "an empty file".into()
                } else {
                    found.join(" ")
                }
            ),
        ));
    }
    Ok(())
}

/// Opens a gzip-compressed raw file (`.gz`), streamed.
pub fn open_gzip(path: &Path, opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    let layout = resolve_layout(path, opts)?;
    layout.data_bytes(path)?; // overflow checked before the file is opened
    let (f, _) = open_file(path)?;
    let mut r = BufReader::with_capacity(READ_BUFFER_BYTES, f);
    check_gzip_magic(path, &mut r)?;
    layout.stream_reader(
        path,
        gzip_source(r),
        StreamKind::Gzip,
        layout.header_bytes,
        "gzip raw",
    )
}

/// The sidecar that describes `header` written with `endian`.
pub fn sidecar_for(header: &VolumeHeader, endian: Endian) -> Sidecar {
    Sidecar {
        dims: Some(header.dims.to_array()),
        dtype: Some(header.voxel_type.name().to_string()),
        endian: Some(endian_name(endian).to_string()),
        spacing: Some(header.spacing.to_array()),
        header_bytes: Some(0),
        time_steps: Some(header.time_steps),
        time_step_seconds: header.time_step_seconds,
    }
}

// ---------------------------------------------------------------------------------------------
// Writing

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A file written under a temporary name in its destination directory and renamed into place on
/// [`AtomicFile::commit`]; dropped uncommitted, the temporary file is removed.
pub(crate) struct AtomicFile {
    dest: PathBuf,
    tmp: PathBuf,
    committed: bool,
}

impl AtomicFile {
    pub(crate) fn create(dest: &Path) -> Result<(AtomicFile, File), FormatError> {
        let name = dest
            .file_name()
            .ok_or_else(|| FormatError::Usage(format!("{}: not a file path", dest.display())))?;
        let dir = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(
            ".{}.{}-{n}.tmp",
            name.to_string_lossy(),
            std::process::id()
        ));
        let f = File::options()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|e| FormatError::io(dest, e))?;
        Ok((
            AtomicFile {
                dest: dest.to_path_buf(),
                tmp,
                committed: false,
            },
            f,
        ))
    }

    pub(crate) fn commit(mut self) -> Result<(), FormatError> {
        std::fs::rename(&self.tmp, &self.dest).map_err(|e| FormatError::io(&self.dest, e))?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// How the samples of a [`StreamWriter`] are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Encoding {
    Plain,
    Gzip,
    Rle,
}

enum Sink {
    Plain(BufWriter<File>),
    Gzip(Box<GzEncoder<BufWriter<File>>>),
    Rle(crate::rle::PackBitsWriter<BufWriter<File>>),
}

impl Sink {
    fn write_all(&mut self, b: &[u8]) -> io::Result<()> {
        match self {
            Sink::Plain(w) => w.write_all(b),
            Sink::Gzip(w) => w.write_all(b),
            Sink::Rle(w) => w.write_all(b),
        }
    }

    fn finish(self) -> io::Result<File> {
        let bw = match self {
            Sink::Plain(w) => w,
            Sink::Gzip(w) => w.finish()?,
            Sink::Rle(w) => w.into_inner(),
        };
        bw.into_inner().map_err(|e| e.into_error())
    }
}

/// The writer behind every byte-stream format: optional prefix (a text header or container
/// header), then the samples (byte-swapped to the file's order, encoded), plus small companion
/// files (sidecar JSON, detached NRRD header) published after the data.
pub(crate) struct StreamWriter {
    path: PathBuf,
    header: VolumeHeader,
    data_file: Option<AtomicFile>,
    sink: Option<Sink>,
    swap_size: usize,
    expected: u64,
    written: u64,
    scratch: Vec<u8>,
    companions: Vec<(AtomicFile, File, Vec<u8>)>,
}

impl StreamWriter {
    /// `prefix` is written unencoded before the samples; `companions` are small files written
    /// with their contents when the data is published.
    pub(crate) fn create(
        path: &Path,
        header: &VolumeHeader,
        endian: Endian,
        encoding: Encoding,
        prefix: &[u8],
        companions: Vec<(PathBuf, Vec<u8>)>,
    ) -> Result<StreamWriter, FormatError> {
        let expected = checked_data_bytes(header.dims, header.voxel_type, header.time_steps)
            .filter(|_| !header.dims.is_empty() && header.time_steps > 0)
            .ok_or_else(|| {
                FormatError::Usage(format!(
                    "{}: cannot write {} × {} time steps",
                    path.display(),
                    header.dims,
                    header.time_steps
                ))
            })?;
        let (atomic, f) = AtomicFile::create(path)?;
        let mut bw = BufWriter::with_capacity(WRITE_BUFFER_BYTES, f);
        bw.write_all(prefix).map_err(|e| FormatError::io(path, e))?;
        let sink = match encoding {
            Encoding::Plain => Sink::Plain(bw),
            Encoding::Gzip => {
                Sink::Gzip(Box::new(GzEncoder::new(bw, Compression::new(GZIP_LEVEL))))
            }
            Encoding::Rle => Sink::Rle(crate::rle::PackBitsWriter::new(bw)),
        };
        let mut comps = Vec::new();
        for (p, content) in companions {
            let (a, f) = AtomicFile::create(&p)?;
            comps.push((a, f, content));
        }
        let vt = header.voxel_type;
        let swap_size = if endian == Endian::native() || vt.size_bytes() == 1 {
            0
        } else {
            vt.size_bytes()
        };
        Ok(StreamWriter {
            path: path.to_path_buf(),
            header: header.clone(),
            data_file: Some(atomic),
            sink: Some(sink),
            swap_size,
            expected,
            written: 0,
            scratch: Vec::new(),
            companions: comps,
        })
    }
}

impl VolumeWriter for StreamWriter {
    fn write_slices(&mut self, data: &[u8]) -> Result<(), FormatError> {
        check_whole_slices(&self.header, data.len())?;
        if self.written + data.len() as u64 > self.expected {
            return Err(FormatError::Usage(format!(
                "{}: write past the end ({} + {} bytes, the header declares {})",
                self.path.display(),
                self.written,
                data.len(),
                self.expected
            )));
        }
        let sink = self.sink.as_mut().ok_or_else(|| {
            FormatError::Usage(format!("{}: writer already failed", self.path.display()))
        })?;
        let res = if let Some(per) = SWAP_CHUNK_BYTES.checked_div(self.swap_size) {
            let mut r = Ok(());
            let chunk = per * self.swap_size;
            for c in data.chunks(chunk) {
                self.scratch.clear();
                self.scratch.extend_from_slice(c);
                swap_in_place(&mut self.scratch, self.swap_size);
                r = sink.write_all(&self.scratch);
                if r.is_err() {
                    break;
                }
            }
            r
        } else {
            sink.write_all(data)
        };
        if let Err(e) = res {
            self.sink = None;
            return Err(FormatError::io(&self.path, e));
        }
        self.written += data.len() as u64;
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), FormatError> {
        if self.written != self.expected {
            return Err(FormatError::Usage(format!(
                "{}: finished after {} of the {} bytes the header declares; nothing was written",
                self.path.display(),
                self.written,
                self.expected
            )));
        }
        let sink = self.sink.take().ok_or_else(|| {
            FormatError::Usage(format!("{}: writer already failed", self.path.display()))
        })?;
        let f = sink.finish().map_err(|e| FormatError::io(&self.path, e))?;
        f.sync_all().map_err(|e| FormatError::io(&self.path, e))?;
        drop(f);
        if let Some(a) = self.data_file.take() {
            a.commit()?;
        }
        for (a, mut f, content) in std::mem::take(&mut self.companions) {
            f.write_all(&content)
                .map_err(|e| FormatError::io(&a.dest, e))?;
            drop(f);
            a.commit()?;
        }
        tracing::debug!(path = %self.path.display(), bytes = self.written, "wrote volume");
        Ok(())
    }
}

/// Creates a writer of a headerless file (plain, gzip or RLE), with a sidecar JSON beside it.
pub(crate) fn create_headerless(
    path: &Path,
    header: &VolumeHeader,
    endian: Endian,
    encoding: Encoding,
) -> Result<Box<dyn VolumeWriter>, FormatError> {
    let sc = sidecar_for(header, endian);
    let json = serde_json::to_vec_pretty(&sc)
        .map_err(|e| FormatError::Usage(format!("sidecar JSON: {e}")))?;
    let prefix = match encoding {
        Encoding::Rle => {
            let total =
                checked_data_bytes(header.dims, header.voxel_type, header.time_steps).unwrap_or(0);
            crate::rle::container_header(total).to_vec()
        }
        _ => Vec::new(),
    };
    let w = StreamWriter::create(
        path,
        header,
        endian,
        encoding,
        &prefix,
        vec![(sidecar_path(path), json)],
    )?;
    Ok(Box::new(w))
}

/// Creates a plain raw writer (with sidecar).
pub fn create(
    path: &Path,
    header: &VolumeHeader,
    endian: Endian,
) -> Result<Box<dyn VolumeWriter>, FormatError> {
    create_headerless(path, header, endian, Encoding::Plain)
}

/// Creates a gzip raw writer (with sidecar).
pub fn create_gzip(
    path: &Path,
    header: &VolumeHeader,
    endian: Endian,
) -> Result<Box<dyn VolumeWriter>, FormatError> {
    create_headerless(path, header, endian, Encoding::Gzip)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn swap_aligned_and_unaligned() {
        let mut v: Vec<u8> = (0u8..17).collect();
        swap_in_place(&mut v[1..17], 4);
        assert_eq!(&v[1..5], &[4, 3, 2, 1]);
        assert_eq!(&v[13..17], &[16, 15, 14, 13]);
        let mut w = vec![1u8, 2, 3, 4, 5, 6, 7, 8];
        swap_in_place(&mut w, 8);
        assert_eq!(w, vec![8, 7, 6, 5, 4, 3, 2, 1]);
    }

    #[test]
    fn size_message() {
        let e = check_plain_size(
            Path::new("volume.raw"),
            16777200,
            0,
            16777216,
            "dims 256×256×256 u8",
            false,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("volume.raw: file has 16777200 bytes, dims 256×256×256 u8 need 16777216"),
            "{e}"
        );
        assert!(e.contains("16 bytes short"), "{e}");
    }

    /// Yields `n` bytes of a counter pattern in odd-sized reads, then an error (or the end).
    struct Pattern {
        n: usize,
        at: usize,
        fail: bool,
    }

    impl Read for Pattern {
        fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
            if self.at == self.n {
                return if self.fail {
                    Err(io::Error::other("boom"))
                } else {
                    Ok(0)
                };
            }
            let k = out.len().min(self.n - self.at).min(777_777);
            for (i, b) in out[..k].iter_mut().enumerate() {
                *b = ((self.at + i) % 251) as u8;
            }
            self.at += k;
            Ok(k)
        }
    }

    #[test]
    fn prefetch_keeps_order_and_errors() {
        for (n, fail) in [
            (0, false),
            (10, false),
            (PREFETCH_CHUNK_BYTES * 3 + 5, false),
            (PREFETCH_CHUNK_BYTES + 1, true),
        ] {
            let mut r = prefetch(Box::new(Pattern { n, at: 0, fail }));
            let mut got = Vec::new();
            let mut buf = vec![0u8; 1_000_003];
            let res = loop {
                match r.read(&mut buf) {
                    Ok(0) => break Ok(()),
                    Ok(k) => got.extend_from_slice(&buf[..k]),
                    Err(e) => break Err(e),
                }
            };
            assert_eq!(got.len(), n);
            assert!(got.iter().enumerate().all(|(i, &b)| b == (i % 251) as u8));
            assert_eq!(res.is_err(), fail);
        }
        // Dropping early stops the thread (no hang).
        let mut r = prefetch(Box::new(Pattern {
            n: usize::MAX,
            at: 0,
            fail: false,
        }));
        let mut b = [0u8; 10];
        r.read_exact(&mut b).unwrap();
        drop(r);
    }
}
