//! A check of a DICOM file's element lengths before `dicom-object` parses it: the parser sets
//! aside (and zero-fills) the length an element header declares before it reads the value, so
//! a damaged or hostile 1 KB file declaring a 4 GB element would cost 4 GB of memory on every
//! open (the fuzzer found a 783-byte file that asked for 408 MB). [`check_lengths`] walks the
//! element headers only — the preamble and meta group, then the data set in its transfer
//! syntax, into sequences and items, over encapsulated pixel fragments — seeking over every
//! value, and refuses the file when a declared length is larger than the bytes left in it.
//!
//! The meta group ends where its group length (0002,0000) says: the parser reads meta elements
//! (in explicit VR little endian) until that many bytes, whatever their group, and starts the
//! data set there. A walk that ended the group at the first element of another group started
//! the data set elsewhere than the parser when the group length was wrong (the fuzzer's 347-byte
//! file: the parser read four more "meta" elements, then an implicit-VR (0000,0000) declaring
//! 788 MB that the walk had never seen).
//!
//! A value of a binary-number VR (US, SS, OW, UL, SL, FL, OF, OL, AT, FD, OD, SV, UV, OV) must
//! be a whole number of values: the parser reads `length / size` values and then goes on as if
//! it had read `length` bytes, so a US value of 39 bytes left it one byte behind the walk,
//! reading the next header from the middle of one (the fuzzer's 753-byte file then asked for
//! 671 MB). Such a file is refused.
//!
//! Deflated data sets are not walked (their inflated size is not known from the file); their
//! meta group still is.

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use dicom_core::Tag;
use dicom_core::dictionary::{DataDictionary, DataDictionaryEntry, VirtualVr};
use dicom_dictionary_std::StandardDataDictionary;

/// How the data set's element headers are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Syntax {
    explicit: bool,
    big_endian: bool,
}

/// VRs whose explicit header has a 16-bit length (PS3.5 7.1.2); every other VR — an unknown
/// one too, which the parser reads as UN — has two reserved bytes and a 32-bit length.
const SHORT_VRS: [&[u8; 2]; 21] = [
    b"AE", b"AS", b"AT", b"CS", b"DA", b"DS", b"DT", b"FL", b"FD", b"IS", b"LO", b"LT", b"PN",
    b"SH", b"SL", b"SS", b"ST", b"TM", b"UI", b"UL", b"US",
];

const UNDEFINED: u32 = 0xFFFF_FFFF;
const ITEM: (u16, u16) = (0xFFFE, 0xE000);
const ITEM_END: (u16, u16) = (0xFFFE, 0xE00D);
const SEQUENCE_END: (u16, u16) = (0xFFFE, 0xE0DD);
const PIXEL_DATA: (u16, u16) = (0x7FE0, 0x0010);
const TRANSFER_SYNTAX: (u16, u16) = (0x0002, 0x0010);

/// An element header: (group, element), the explicit VR if written, the declared length.
type Header = ((u16, u16), Option<[u8; 2]>, u32);

struct Walker<R> {
    r: R,
    pos: u64,
    len: u64,
}

impl<R: Read + Seek> Walker<R> {
    fn left(&self) -> u64 {
        self.len.saturating_sub(self.pos)
    }

    fn bytes<const N: usize>(&mut self) -> Result<[u8; N], String> {
        let mut b = [0u8; N];
        self.r.read_exact(&mut b).map_err(|_| {
            format!(
                "the file ends inside an element header at byte {}",
                self.pos
            )
        })?;
        self.pos += N as u64;
        Ok(b)
    }

    fn skip(&mut self, n: u64) -> Result<(), String> {
        self.r
            .seek(SeekFrom::Current(n as i64))
            .map_err(|e| format!("cannot seek over {n} bytes at byte {}: {e}", self.pos))?;
        self.pos += n;
        Ok(())
    }

    /// One element header: tag, explicit VR (when the syntax has them and the tag is not an
    /// item or delimiter) and length.
    fn header(&mut self, syntax: Syntax) -> Result<Header, String> {
        let u16_of = |b: [u8; 2]| {
            if syntax.big_endian {
                u16::from_be_bytes(b)
            } else {
                u16::from_le_bytes(b)
            }
        };
        let u32_of = |b: [u8; 4]| {
            if syntax.big_endian {
                u32::from_be_bytes(b)
            } else {
                u32::from_le_bytes(b)
            }
        };
        let tag = (u16_of(self.bytes::<2>()?), u16_of(self.bytes::<2>()?));
        if tag.0 == 0xFFFE || !syntax.explicit {
            return Ok((tag, None, u32_of(self.bytes::<4>()?)));
        }
        let vr = self.bytes::<2>()?;
        let len = if SHORT_VRS.contains(&&vr) {
            u16_of(self.bytes::<2>()?) as u32
        } else {
            self.bytes::<2>()?;
            u32_of(self.bytes::<4>()?)
        };
        Ok((tag, Some(vr), len))
    }

    fn check(&self, tag: (u16, u16), len: u32) -> Result<(), String> {
        if len as u64 > self.left() {
            return Err(format!(
                "element ({:04X},{:04X}) at byte {} declares {len} bytes, more than the {} left in the file",
                tag.0,
                tag.1,
                self.pos,
                self.left()
            ));
        }
        Ok(())
    }
}

/// Bytes per value of a binary-number VR (1 for every other, byte- or text-valued, VR).
fn value_size(vr: [u8; 2]) -> u32 {
    match &vr {
        b"US" | b"SS" | b"OW" => 2,
        b"UL" | b"SL" | b"FL" | b"OF" | b"OL" | b"AT" => 4,
        b"FD" | b"OD" | b"SV" | b"UV" | b"OV" => 8,
        _ => 1,
    }
}

/// The VR the parser reads an element with: the explicit one, else (implicit VR) OW for pixel
/// and overlay data and the standard dictionary's for the rest (US for US-or-SS, OW for
/// OB-or-OW), UN when the dictionary does not know the tag.
fn parsed_vr(tag: (u16, u16), vr: Option<[u8; 2]>) -> [u8; 2] {
    if let Some(v) = vr {
        return v;
    }
    if tag == PIXEL_DATA || (tag.0 >> 8 == 0x60 && tag.1 == 0x3000) {
        return *b"OW";
    }
    StandardDataDictionary
        .by_tag(Tag(tag.0, tag.1))
        .map_or(*b"UN", |e| e.vr().relaxed().to_bytes())
}

/// Refuses a defined length that is not a whole number of the element's values (see the module
/// note).
fn check_whole_values(
    tag: (u16, u16),
    vr: Option<[u8; 2]>,
    len: u32,
    at: u64,
) -> Result<(), String> {
    let v = parsed_vr(tag, vr);
    let size = value_size(v);
    if !len.is_multiple_of(size) {
        return Err(format!(
            "element ({:04X},{:04X}) at byte {at} declares {len} bytes, not a whole number of its \
             {size}-byte {} values",
            tag.0,
            tag.1,
            String::from_utf8_lossy(&v)
        ));
    }
    Ok(())
}

/// Whether the element is a sequence (its items hold data sets): its explicit VR, else the
/// standard dictionary's.
fn is_sequence(tag: (u16, u16), vr: Option<[u8; 2]>) -> bool {
    match vr {
        Some(v) => &v == b"SQ",
        None => StandardDataDictionary
            .by_tag(Tag(tag.0, tag.1))
            .is_some_and(|e| e.vr() == VirtualVr::Exact(dicom_core::VR::SQ)),
    }
}

/// Refuses `path` when one of its elements declares more bytes than the file has left (see
/// the module note). A file that does not look like DICOM Part 10 passes: the parser names
/// what is wrong with it.
pub(crate) fn check_lengths(path: &Path) -> Result<(), String> {
    let f = File::open(path).map_err(|e| e.to_string())?;
    let len = f.metadata().map_err(|e| e.to_string())?.len();
    let mut w = Walker {
        r: BufReader::with_capacity(4096, f),
        pos: 0,
        len,
    };
    // The preamble, when there is one, then "DICM".
    let mut head = [0u8; 132];
    if w.r.read_exact(&mut head).is_err() {
        return Ok(());
    }
    let start = if &head[128..132] == b"DICM" {
        132
    } else if &head[..4] == b"DICM" {
        4
    } else {
        return Ok(());
    };
    w.r.seek(SeekFrom::Start(start))
        .map_err(|e| e.to_string())?;
    w.pos = start;
    // The meta group: explicit VR little endian, group 2.
    let meta = Syntax {
        explicit: true,
        big_endian: false,
    };
    let mut transfer = String::new();
    // The group length first: without it (or with another length than 4) the parser refuses the
    // file itself. Then, as the parser reads them, elements until that many bytes, whatever
    // their group: the data set starts there.
    if w.left() < 12 {
        return Ok(());
    }
    let (tag, _, n) = w.header(meta)?;
    if tag != (0x0002, 0x0000) || n != 4 {
        return Ok(());
    }
    let group_length = u32::from_le_bytes(w.bytes::<4>()?) as u64;
    let meta_start = w.pos;
    while w.pos - meta_start < group_length {
        if w.left() < 8 {
            return Ok(());
        }
        let (tag, _, n) = w.header(meta)?;
        w.check(tag, n)?;
        if tag == TRANSFER_SYNTAX && n <= 64 {
            let mut b = vec![0u8; n as usize];
            w.r.read_exact(&mut b).map_err(|e| e.to_string())?;
            w.pos += n as u64;
            transfer = String::from_utf8_lossy(&b)
                .trim_end_matches(['\0', ' '])
                .to_string();
        } else {
            w.skip(n as u64)?;
        }
    }
    let syntax = match transfer.as_str() {
        "1.2.840.10008.1.2" => Syntax {
            explicit: false,
            big_endian: false,
        },
        "1.2.840.10008.1.2.2" => Syntax {
            explicit: true,
            big_endian: true,
        },
        // Deflated: the data set is compressed (see the module note).
        "1.2.840.10008.1.2.1.99" | "1.2.840.10008.1.2.8.1" => return Ok(()),
        _ => Syntax {
            explicit: true,
            big_endian: false,
        },
    };
    // The data set. Sequences and their items are walked into (their elements are checked one
    // by one); the items of encapsulated pixel data are fragments, skipped whole.
    let mut fragments = false;
    while w.left() >= 8 {
        let (tag, vr, n) = w.header(syntax)?;
        if tag == ITEM_END {
            continue;
        }
        if tag == SEQUENCE_END {
            fragments = false;
            continue;
        }
        if tag == ITEM {
            if n != UNDEFINED {
                w.check(tag, n)?;
                if fragments {
                    w.skip(n as u64)?;
                }
            }
            continue;
        }
        if n == UNDEFINED {
            // An undefined-length value: a sequence, or encapsulated pixel data.
            fragments = tag == PIXEL_DATA;
            continue;
        }
        w.check(tag, n)?;
        check_whole_values(tag, vr, n, w.pos)?;
        if !is_sequence(tag, vr) {
            w.skip(n as u64)?;
        }
    }
    Ok(())
}
