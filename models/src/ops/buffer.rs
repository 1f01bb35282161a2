//! Output buffers built piece by piece on the rayon pool, and per-thread scratch.
//!
//! Why: `vec![0f32; n]` of a large block that the allocator reuses is a memset on the calling
//! thread, which in the trainer is Burn's thread while the pool waits. At 640 px these memsets
//! were a quarter of that thread's time and left a core idle (`perf`, issue 23). Here each piece
//! is zeroed by the worker that fills it, just before it does, while the piece is in its cache;
//! [`par_written`] skips even that for pieces that the filler overwrites whole (the zeroing was
//! still 5 % of a 640 px step).

use std::cell::Cell;
use std::mem::MaybeUninit;

use rayon::prelude::*;

thread_local! {
    /// This thread's spare scratch buffer, lent out by [`with_scratch`].
    static SPARE: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// Runs `f` on `len` floats of this thread's scratch, whose contents are whatever an earlier
/// user left (finite floats, or zeros when new): `f` must write what it reads.
///
/// Why: the convolutions' column bands, a few hundred KiB per image, were fresh `vec!`s: a
/// memset, and page faults whenever the allocator had handed the block back to the kernel.
/// A nested call on the same thread (a task stolen while `f` waits) gets a buffer of its own.
pub(crate) fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    let mut buf = SPARE.with(Cell::take);
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    let out = f(&mut buf[..len]);
    SPARE.with(|spare| {
        let other = spare.take();
        spare.set(if other.len() > buf.len() { other } else { buf });
    });
    out
}

/// `len` floats made by `fill(i, piece_i)` on the pool, where piece `i` is elements
/// `[i·piece, min((i+1)·piece, len))` and starts zeroed. With `parallel` false the pieces are
/// filled in order on the calling thread (for callers that parallelise inside `fill`).
pub(crate) fn par_buffer(
    len: usize,
    piece: usize,
    parallel: bool,
    fill: impl Fn(usize, &mut [f32]) + Sync,
) -> Vec<f32> {
    let fill = |i: usize, p: &mut [MaybeUninit<f32>]| {
        p.fill(MaybeUninit::new(0.0));
        // SAFETY: every element of `p` was initialised just above, and `MaybeUninit<f32>` has
        // the layout of `f32`.
        fill(i, unsafe {
            &mut *(p as *mut [MaybeUninit<f32>] as *mut [f32])
        });
    };
    // SAFETY: the closure initialises every element of its piece before anything else.
    unsafe { par_written(len, piece, parallel, fill) }
}

/// The most pieces one task takes when `count` are shared out: at least four tasks per thread,
/// so that a worker which joins late still finds work (rayon's own split leaves pairs of
/// images, and an op's tail could keep one core waiting for a quarter of it).
pub(crate) fn max_leaf(count: usize) -> usize {
    (count / (4 * rayon::current_num_threads())).max(1)
}

/// `s` viewed as possibly uninitialised, for writers that take such buffers.
///
/// # Safety
/// Whatever writes through the view must write initialised values only.
pub(crate) unsafe fn as_uninit(s: &mut [f32]) -> &mut [MaybeUninit<f32>] {
    // SAFETY: `MaybeUninit<f32>` has the layout of `f32`; the caller keeps the values initialised.
    unsafe { &mut *(s as *mut [f32] as *mut [MaybeUninit<f32>]) }
}

/// Like [`par_buffer`], but each piece is handed to `fill` uninitialised.
///
/// # Safety
/// `fill` must write every element of the piece it is given (or panic).
pub(crate) unsafe fn par_written(
    len: usize,
    piece: usize,
    parallel: bool,
    fill: impl Fn(usize, &mut [MaybeUninit<f32>]) + Sync,
) -> Vec<f32> {
    // SAFETY: the caller's promise, passed on.
    unsafe { par_written_with(len, piece, parallel, fill) }.0
}

/// [`par_written`] whose `fill` also returns a value per piece (a partial sum, say), kept in
/// piece order.
///
/// # Safety
/// `fill` must write every element of the piece it is given (or panic).
pub(crate) unsafe fn par_written_with<T: Send>(
    len: usize,
    piece: usize,
    parallel: bool,
    fill: impl Fn(usize, &mut [MaybeUninit<f32>]) -> T + Sync,
) -> (Vec<f32>, Vec<T>) {
    let mut out: Vec<f32> = Vec::with_capacity(len);
    let spare = &mut out.spare_capacity_mut()[..len];
    let piece = piece.max(1);
    let per_piece: Vec<T> = if parallel {
        let leaf = max_leaf(len.div_ceil(piece));
        spare
            .par_chunks_mut(piece)
            .with_max_len(leaf)
            .enumerate()
            .map(|(i, p)| fill(i, p))
            .collect()
    } else {
        spare
            .chunks_mut(piece)
            .enumerate()
            .map(|(i, p)| fill(i, p))
            .collect()
    };
    // SAFETY: the pieces cover `[0, len)` and the caller's `fill` wrote every one of them.
    unsafe { out.set_len(len) };
    (out, per_piece)
}

/// Two buffers made together on the pool: `fill(i, a_i, b_i)` gets piece `i` of each (`piece_a`
/// and `piece_b` long), uninitialised; both must have the same number of pieces.
///
/// # Safety
/// `fill` must write every element of both pieces it is given (or panic).
pub(crate) unsafe fn par_written_pair<U: Send>(
    [len_a, piece_a]: [usize; 2],
    [len_b, piece_b]: [usize; 2],
    fill: impl Fn(usize, &mut [MaybeUninit<f32>], &mut [MaybeUninit<U>]) + Sync,
) -> (Vec<f32>, Vec<U>) {
    let (piece_a, piece_b) = (piece_a.max(1), piece_b.max(1));
    let pieces = len_a.div_ceil(piece_a);
    assert_eq!(
        pieces,
        len_b.div_ceil(piece_b),
        "par_written_pair: piece counts"
    );
    let mut a: Vec<f32> = Vec::with_capacity(len_a);
    let mut b: Vec<U> = Vec::with_capacity(len_b);
    a.spare_capacity_mut()[..len_a]
        .par_chunks_mut(piece_a)
        .zip(b.spare_capacity_mut()[..len_b].par_chunks_mut(piece_b))
        .with_max_len(max_leaf(pieces))
        .enumerate()
        .for_each(|(i, (pa, pb))| fill(i, pa, pb));
    // SAFETY: the pieces cover both buffers, and the caller's `fill` wrote all of each.
    unsafe {
        a.set_len(len_a);
        b.set_len(len_b);
    }
    (a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_piece_starts_zeroed_and_is_kept() {
        for parallel in [false, true] {
            let v = par_buffer(10, 4, parallel, |i, p| {
                assert!(p.iter().all(|&x| x == 0.0), "piece {i} starts zeroed");
                assert_eq!(p.len(), if i == 2 { 2 } else { 4 }, "piece {i}");
                p[0] = i as f32 + 1.0;
            });
            assert_eq!(v, [1., 0., 0., 0., 2., 0., 0., 0., 3., 0.]);
        }
        assert!(par_buffer(0, 8, true, |_, _| panic!("no pieces")).is_empty());
    }

    #[test]
    fn scratch_is_reused_and_a_nested_call_gets_its_own() {
        let first = with_scratch(4, |s| {
            s.fill(7.0);
            s.as_ptr() as usize
        });
        with_scratch(3, |s| {
            assert_eq!(s.as_ptr() as usize, first, "the same buffer, lent again");
            assert_eq!(s, [7.0; 3], "contents left by the earlier user");
            with_scratch(2, |inner| {
                assert_ne!(inner.as_ptr(), s.as_ptr(), "nested: a buffer of its own");
                inner.fill(1.0);
            });
            assert_eq!(s, [7.0; 3], "untouched by the nested call");
        });
    }

    #[test]
    fn paired_pieces_are_filled_together() {
        // SAFETY: each call writes both of its pieces whole.
        let (a, b) = unsafe {
            par_written_pair([6, 2], [3, 1], |i, pa, pb| {
                pa.fill(MaybeUninit::new(i as f32));
                pb[0].write(10 * i as u32);
            })
        };
        assert_eq!(a, [0., 0., 1., 1., 2., 2.]);
        assert_eq!(b, [0, 10, 20]);
    }

    #[test]
    fn piece_values_come_back_in_piece_order() {
        for parallel in [false, true] {
            // SAFETY: each call writes its whole piece.
            let (v, firsts) = unsafe {
                par_written_with(7, 3, parallel, |i, p| {
                    p.fill(MaybeUninit::new(i as f32));
                    (i, p.len())
                })
            };
            assert_eq!(v, [0., 0., 0., 1., 1., 1., 2.]);
            assert_eq!(firsts, [(0, 3), (1, 3), (2, 1)]);
        }
    }
}
