//! Large result buffers. A fresh zeroed vector of many megabytes comes straight from `mmap`
//! and its pages are only mapped when first written; with 4 KiB pages that is one page fault
//! per 4 KiB, which on this kind of VM costs more than the kernel that writes the result (a 64 MiB
//! gradient-magnitude volume: about 16 000 faults, half of its CPU time). Asking for transparent
//! huge pages (`madvise(MADV_HUGEPAGE)`, honoured where THP is in `madvise` or `always` mode)
//! before the first write makes that 32 faults of 2 MiB. The advice changes no contents and no
//! semantics; where it is unsupported or refused nothing happens.

/// Bytes from which a result asks for huge pages (smaller ones gain nothing).
const HUGE_FROM: usize = 4 << 20;

/// A zeroed vector of `n` samples whose memory is advised to use huge pages when large.
pub(crate) fn zeroed_vec<T: bytemuck::Zeroable + Clone>(n: usize) -> Vec<T> {
    let v = vec![T::zeroed(); n];
    advise_huge_pages(&v);
    v
}

/// Advises the kernel to back `v`'s (not yet touched) pages with transparent huge pages.
pub(crate) fn advise_huge_pages<T>(v: &[T]) {
    let bytes = std::mem::size_of_val(v);
    if bytes < HUGE_FROM {
        return;
    }
    #[cfg(target_os = "linux")]
    {
        const PAGE: usize = 4096;
        let start = v.as_ptr() as usize;
        let first = start.next_multiple_of(PAGE);
        let end = (start + bytes) / PAGE * PAGE;
        if end > first {
            // SAFETY: `first..end` lies inside the live allocation of `v` and is page-aligned;
            // MADV_HUGEPAGE is only a hint about how to back those pages and never changes
            // their contents, so no Rust-visible memory changes. Unsafe because `madvise`
            // takes a raw pointer; it is used here because the page faults of large fresh
            // results were measured to dominate the gradient-magnitude kernel.
            #[allow(unsafe_code)]
            let rc = unsafe {
                libc::madvise(first as *mut libc::c_void, end - first, libc::MADV_HUGEPAGE)
            };
            if rc != 0 {
                tracing::trace!("madvise(MADV_HUGEPAGE) refused for {} bytes", end - first);
            }
        }
    }
}
