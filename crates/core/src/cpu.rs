//! Which SIMD builds this CPU runs: one run-time detection, cached for the process, and the
//! tokens that prove its answer. Voltile is built for baseline x86-64 (SSE2); its hottest loops
//! have a second build inside `#[target_feature]` functions (the process crate's AVX2 slice
//! loops, the renderer's AVX2 / AVX-512 ray packets). Calling such a function on a CPU without
//! the feature is undefined behaviour, so each one takes a token: [`Avx2`] or [`Avx512`], whose
//! only source is [`avx2`] / [`avx512`], i.e. this detection. Safe code therefore cannot reach a
//! kernel the CPU lacks; the one `unsafe` call inside each kernel's entry rests on the token.
//!
//! `VOLTILE_NO_AVX2` (set to anything, e.g. `1`) switches every SIMD build off (no token of
//! either kind); `VOLTILE_NO_AVX512` keeps the AVX2 builds but gives no [`Avx512`]. Both are read
//! once, at the first detection.

use std::sync::OnceLock;

/// Proof that this CPU executes AVX2 instructions and that `VOLTILE_NO_AVX2` is not set. Only
/// [`avx2`] (and [`Avx512::avx2`]) give one; it has no public constructor, no `Default`, so
/// outside this module it cannot be made from nothing:
///
/// ```compile_fail,E0451
/// let forged = voltile_core::cpu::Avx2 { _detected: () }; // error: the field is private
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Avx2 {
    _detected: (),
}

/// Proof that this CPU executes everything the renderer's AVX-512 build enables — AVX2,
/// AVX-512F and VL, and FMA and F16C, which rustc's `avx512f` implies — and that neither
/// `VOLTILE_NO_AVX2` nor `VOLTILE_NO_AVX512` is set. Only [`avx512`] gives one:
///
/// ```compile_fail,E0451
/// let forged = voltile_core::cpu::Avx512 { _detected: () }; // error: the field is private
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Avx512 {
    _detected: (),
}

impl Avx512 {
    /// The AVX2 token this one implies (for running the AVX2 build on an AVX-512 CPU).
    pub fn avx2(self) -> Avx2 {
        Avx2 { _detected: () }
    }
}

/// The cached detection: (AVX2, AVX-512 build).
fn detected() -> (Option<Avx2>, Option<Avx512>) {
    static FEATURES: OnceLock<(Option<Avx2>, Option<Avx512>)> = OnceLock::new();
    *FEATURES.get_or_init(|| {
        let off = |name: &str| std::env::var_os(name).is_some();
        let (has_avx2, has_avx512) = cpu_has();
        let avx2 = (has_avx2 && !off("VOLTILE_NO_AVX2")).then_some(Avx2 { _detected: () });
        let avx512 = (avx2.is_some() && has_avx512 && !off("VOLTILE_NO_AVX512"))
            .then_some(Avx512 { _detected: () });
        (avx2, avx512)
    })
}

/// What the CPU itself reports: (AVX2, every feature of the AVX-512 build).
fn cpu_has() -> (bool, bool) {
    #[cfg(target_arch = "x86_64")]
    {
        (
            std::is_x86_feature_detected!("avx2"),
            std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx512vl")
                && std::is_x86_feature_detected!("fma")
                && std::is_x86_feature_detected!("f16c"),
        )
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        (false, false)
    }
}

/// The AVX2 token, when this CPU runs AVX2 and `VOLTILE_NO_AVX2` is not set.
pub fn avx2() -> Option<Avx2> {
    detected().0
}

/// The AVX-512 token, when this CPU runs every feature of the AVX-512 build and neither
/// `VOLTILE_NO_AVX2` nor `VOLTILE_NO_AVX512` is set.
pub fn avx512() -> Option<Avx512> {
    detected().1
}

/// Whether the packet kernels read their lookup tables with one 16-byte load per lane rather
/// than a gather per channel: on AMD CPUs, where gathers were measured slow
/// (`bench/render/RESULTS.md`: 256³ unshaded frames 0.70–0.79 of the time with the loads on an
/// AMD EPYC); elsewhere the gathers stay until loads are measured faster there.
/// `VOLTILE_TABLE_LOADS=1` / `=0` forces the choice (for measuring). Read once.
pub fn table_loads() -> bool {
    static CHOICE: OnceLock<bool> = OnceLock::new();
    *CHOICE.get_or_init(|| match std::env::var("VOLTILE_TABLE_LOADS").as_deref() {
        Ok("1") => true,
        Ok("0") => false,
        _ => vendor() == Some(*b"AuthenticAMD"),
    })
}

/// The SIMD build the renderer's packets and the process kernels run on this CPU: `"AVX-512"`,
/// `"AVX2"` or `"scalar"` (the detection above, switches included).
pub fn isa_path() -> &'static str {
    if avx512().is_some() {
        "AVX-512"
    } else if avx2().is_some() {
        "AVX2"
    } else {
        "scalar"
    }
}

/// What a measurement ran on, so that figures from different CPUs are never compared by
/// accident: the CPU's brand string and vendor (CPUID), the SIMD path and table reads chosen
/// here, the worker threads, and the load average (Linux `/proc/loadavg`) when it was taken.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Machine {
    pub cpu: String,
    pub vendor: String,
    pub isa: &'static str,
    pub table_loads: bool,
    pub threads: usize,
    /// The 1-, 5- and 15-minute load averages; `None` where the system does not say.
    pub load_average: Option<[f64; 3]>,
}

impl Machine {
    /// This machine now, with `threads` workers (a benchmark's rayon pool).
    pub fn detect(threads: usize) -> Machine {
        Machine {
            cpu: brand().unwrap_or_else(|| "unknown CPU".into()),
            vendor: vendor().map_or_else(
                || "unknown vendor".into(),
                |v| String::from_utf8_lossy(&v).trim().to_string(),
            ),
            isa: isa_path(),
            table_loads: table_loads(),
            threads,
            load_average: load_average(),
        }
    }

    /// One line for a benchmark's header, e.g. `CPU: AMD EPYC 7B13 (AuthenticAMD); ISA path:
    /// AVX2, table loads; 2 threads; load average 0.52 0.61 0.70`.
    pub fn describe(&self) -> String {
        let load = self.load_average.map_or_else(
            || "unknown".into(),
            |l| format!("{:.2} {:.2} {:.2}", l[0], l[1], l[2]),
        );
        format!(
            "CPU: {} ({}); ISA path: {}, {}; {} threads; load average {load}",
            self.cpu,
            self.vendor,
            self.isa,
            if self.table_loads {
                "table loads"
            } else {
                "table gathers"
            },
            self.threads
        )
    }
}

/// The 1-, 5- and 15-minute load averages, from `/proc/loadavg` (Linux); `None` elsewhere.
pub fn load_average() -> Option<[f64; 3]> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = s.split_whitespace().map(|v| v.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

/// The CPU's brand string (CPUID leaves 0x8000_0002..4), on x86-64 CPUs that have it.
fn brand() -> Option<String> {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::__cpuid;
        if __cpuid(0x8000_0000).eax < 0x8000_0004 {
            return None;
        }
        let mut b = Vec::with_capacity(48);
        for leaf in 0x8000_0002u32..=0x8000_0004 {
            let r = __cpuid(leaf);
            for w in [r.eax, r.ebx, r.ecx, r.edx] {
                b.extend_from_slice(&w.to_le_bytes());
            }
        }
        let s = String::from_utf8_lossy(&b)
            .trim_matches(char::from(0))
            .trim()
            .to_string();
        (!s.is_empty()).then_some(s)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        None
    }
}

/// The CPU vendor's identification string (CPUID leaf 0), on x86-64.
fn vendor() -> Option<[u8; 12]> {
    #[cfg(target_arch = "x86_64")]
    {
        let r = std::arch::x86_64::__cpuid(0);
        let mut v = [0u8; 12];
        v[..4].copy_from_slice(&r.ebx.to_le_bytes());
        v[4..8].copy_from_slice(&r.edx.to_le_bytes());
        v[8..].copy_from_slice(&r.ecx.to_le_bytes());
        Some(v)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vendor string is the kernel's `vendor_id`.
    #[cfg(all(target_os = "linux", target_arch = "x86_64"))]
    #[test]
    fn the_vendor_is_the_kernels() {
        let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let id = info
            .lines()
            .find(|l| l.starts_with("vendor_id"))
            .and_then(|l| l.split(':').nth(1))
            .map(|v| v.trim().to_string());
        let v = vendor().map(|b| String::from_utf8_lossy(&b).to_string());
        assert_eq!(v, id);
    }

    /// The brand string is the kernel's `model name`, and a description names it with the
    /// path chosen.
    #[cfg(all(target_os = "linux", target_arch = "x86_64"))]
    #[test]
    fn the_machine_is_the_kernels_cpu() {
        let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let model = info
            .lines()
            .find(|l| l.starts_with("model name"))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.split_whitespace().collect::<Vec<_>>().join(" "));
        let m = Machine::detect(3);
        let squeezed = m.cpu.split_whitespace().collect::<Vec<_>>().join(" ");
        assert_eq!(Some(squeezed), model);
        assert!(m.load_average.is_some());
        let d = m.describe();
        assert!(
            d.contains(&m.cpu) && d.contains(isa_path()) && d.contains("3 threads"),
            "{d}"
        );
    }

    /// The tokens agree with the kernel's own account of the CPU (`/proc/cpuinfo`, read
    /// independently of the detection) and with the switches; an AVX-512 token implies AVX2.
    #[cfg(all(target_os = "linux", target_arch = "x86_64"))]
    #[test]
    fn tokens_follow_the_cpu_and_the_switches() {
        let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let flags: Vec<&str> = info
            .lines()
            .find(|l| l.starts_with("flags"))
            .map(|l| l.split_whitespace().collect())
            .unwrap_or_default();
        assert!(flags.contains(&"sse2"), "no flags line in /proc/cpuinfo");
        let has = |f: &str| flags.contains(&f);
        let on = |name: &str| std::env::var_os(name).is_none();
        let a2 = has("avx2") && on("VOLTILE_NO_AVX2");
        let a512 = a2
            && ["avx512f", "avx512vl", "fma", "f16c"]
                .iter()
                .all(|f| has(f))
            && on("VOLTILE_NO_AVX512");
        assert_eq!(avx2().is_some(), a2);
        assert_eq!(avx512().is_some(), a512);
        if let Some(t) = avx512() {
            assert_eq!(Some(t.avx2()), avx2());
        }
    }
}
