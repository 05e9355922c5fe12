//! The MP4: Debian's `ffmpeg` (found on `PATH`) as a child process, fed the PNG frames one by
//! one on its standard input (`image2pipe`) and writing H.264 in yuv420p to a temporary file
//! beside the output, renamed over it when ffmpeg succeeds. Because the frames go through a
//! pipe, a failure is known at the frame being sent; ffmpeg's `-progress` report gives the
//! frames it had encoded when it fails after taking them all. Either way the error names the
//! frame, keeps ffmpeg's own words, and leaves the PNGs and no partial MP4.

use super::MovieError;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

const MISSING: &str = "ffmpeg was not found on PATH: writing an MP4 needs it (Debian: \
                       apt-get install ffmpeg); -o DIR/ writes the PNG frames without it";

/// Checks that `ffmpeg` can be run.
pub fn check_ffmpeg() -> Result<(), MovieError> {
    match Command::new("ffmpeg")
        .arg("-version")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
    {
        Ok(s) if s.success() => Ok(()),
        Ok(s) => Err(MovieError::FfmpegMissing(format!(
            "ffmpeg -version failed ({s}): writing an MP4 needs a working ffmpeg; -o DIR/ \
             writes the PNG frames without it"
        ))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            Err(MovieError::FfmpegMissing(MISSING.into()))
        }
        Err(e) => Err(MovieError::FfmpegMissing(format!("running ffmpeg: {e}"))),
    }
}

/// The last lines of ffmpeg's error output (or its exit status when it said nothing).
fn words(stderr: &str, status: Option<std::process::ExitStatus>) -> String {
    let lines: Vec<&str> = stderr
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    let tail = lines[lines.len().saturating_sub(4)..].join(" / ");
    match (tail.is_empty(), status) {
        (false, _) => format!("ffmpeg: {tail}"),
        (true, Some(s)) => format!("ffmpeg {s}"),
        (true, None) => "ffmpeg stopped".into(),
    }
}

/// Encodes the PNG `frames`, in order, at `fps` into the H.264 MP4 `out` (even sizes),
/// with `comment` in its metadata.
pub fn encode_mp4(
    frames: &[PathBuf],
    fps: f64,
    out: &Path,
    comment: &str,
) -> Result<(), MovieError> {
    let dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = out.file_name().unwrap_or_default().to_string_lossy();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let rate = format!("{fps}");
    let mut child = Command::new("ffmpeg")
        .args([
            "-hide_banner",
            "-nostats",
            "-loglevel",
            "error",
            "-xerror",
            "-y",
        ])
        .args([
            "-f",
            "image2pipe",
            "-framerate",
            &rate,
            "-c:v",
            "png",
            "-i",
            "-",
        ])
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p", "-r", &rate])
        .args(["-movflags", "+faststart", "-metadata"])
        .arg(format!("comment={comment}"))
        .args(["-progress", "pipe:1", "-f", "mp4"])
        .arg(&tmp)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                MovieError::FfmpegMissing(MISSING.into())
            } else {
                MovieError::Ffmpeg(format!("starting ffmpeg: {e}"))
            }
        })?;
    // ffmpeg's progress report: the last `frame=N` (frames encoded).
    let encoded = Arc::new(AtomicU64::new(0));
    let stdout = child.stdout.take().map(|s| {
        let encoded = Arc::clone(&encoded);
        std::thread::spawn(move || {
            for line in BufReader::new(s).lines().map_while(Result::ok) {
                if let Some(n) = line.strip_prefix("frame=")
                    && let Ok(n) = n.trim().parse::<u64>()
                {
                    encoded.store(n, Ordering::Relaxed);
                }
            }
        })
    });
    let stderr = child.stderr.take().map(|mut s| {
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = s.read_to_string(&mut text);
            text
        })
    });
    // Feed the frames; a closed pipe means ffmpeg stopped at this frame.
    let mut stopped_at: Option<usize> = None;
    let mut unreadable: Option<(usize, std::io::Error)> = None;
    if let Some(mut stdin) = child.stdin.take() {
        for (i, f) in frames.iter().enumerate() {
            let bytes = match std::fs::read(f) {
                Ok(b) => b,
                Err(e) => {
                    unreadable = Some((i, e));
                    break;
                }
            };
            if stdin.write_all(&bytes).is_err() {
                stopped_at = Some(i);
                break;
            }
        }
        // Dropping stdin ends ffmpeg's input.
    }
    if unreadable.is_some() {
        let _ = child.kill();
    }
    let status = child.wait().ok();
    if let Some(h) = stdout {
        let _ = h.join();
    }
    let stderr_text = stderr.and_then(|h| h.join().ok()).unwrap_or_default();
    let ok = status.is_some_and(|s| s.success()) && stopped_at.is_none() && unreadable.is_none();
    if ok {
        return std::fs::rename(&tmp, out).map_err(|source| MovieError::Io {
            path: out.to_path_buf(),
            source,
        });
    }
    let _ = std::fs::remove_file(&tmp);
    let n = frames.len();
    let kept = format!(
        "the {n} PNG frames are kept in {}/ (voltile movie --resume encodes them again)",
        frames
            .first()
            .and_then(|f| f.parent())
            .unwrap_or(Path::new("."))
            .display()
    );
    let frame = |i: usize| {
        frames
            .get(i)
            .map(|f| f.display().to_string())
            .unwrap_or_default()
    };
    if let Some((i, e)) = unreadable {
        return Err(MovieError::Ffmpeg(format!(
            "encoding {}: frame {i} ({}) cannot be read: {e}; {kept}",
            out.display(),
            frame(i)
        )));
    }
    let what = words(&stderr_text, status);
    let at = match stopped_at {
        Some(i) => format!("stopped taking frames at frame {i} ({})", frame(i)),
        None => {
            let done = encoded.load(Ordering::Relaxed) as usize;
            if done < n {
                format!(
                    "failed at frame {done} ({}), after encoding {done} of {n} frames",
                    frame(done)
                )
            } else {
                format!(
                    "failed after encoding all {n} frames (the last: {})",
                    frame(n.saturating_sub(1))
                )
            }
        }
    };
    Err(MovieError::Ffmpeg(format!(
        "encoding {}: ffmpeg {at}: {what}; {kept}",
        out.display()
    )))
}
