//! Large working arrays the renderers gather from at random: backed by
//! transparent huge pages where the kernel offers them on request
//! (`madvise` mode), so their look-ups do not also miss the TLB. NumPy does
//! the same for the arrays it allocates, the volume among them.

/// `n` copies of `T::default()`, in huge pages where the default is all
/// zero bytes (then the allocation is still untouched when advised).
pub fn zeroed<T: Copy + Default>(n: usize) -> Vec<T> {
    let v = vec![T::default(); n];
    advise_huge(&v);
    v
}

/// Ask for huge pages over the whole 2 MiB pages inside `v`; pages not
/// touched yet are then faulted in as huge pages. A hint only: any failure
/// leaves ordinary pages.
fn advise_huge<T>(v: &[T]) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let start = v.as_ptr() as usize;
        let end = start + std::mem::size_of_val(v);
        let (a, b) = (start.next_multiple_of(HUGE), end / HUGE * HUGE);
        if b > a {
            // SAFETY: [a, b) lies inside the allocation of `v`; madvise
            // changes no contents, only how the pages are backed.
            unsafe { libc::madvise(a as *mut libc::c_void, b - a, libc::MADV_HUGEPAGE) };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = v;
}

#[cfg(test)]
mod tests {
    #[test]
    fn zeroed_is_zero_and_sized() {
        let v: Vec<[i8; 4]> = super::zeroed(3 << 20);
        assert_eq!(v.len(), 3 << 20);
        assert!(v.iter().all(|x| *x == [0; 4]));
    }
}
