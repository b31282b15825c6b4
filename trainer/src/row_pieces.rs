//! Fixed row pieces for the update's hand-written backward passes (the input side, the head,
//! APS's aux head): the rows are cut into [`PIECES`] contiguous pieces whose sums are added in
//! piece order, and the pieces run on their own threads where the update's thread count allows
//! — so the result is the same bits for any `learner_threads`.

use std::ops::Range;

/// How many pieces (the trainer's two cores).
pub const PIECES: usize = 2;

/// Contiguous row ranges covering `0..rows`: [`PIECES`] pieces cut on multiples of `block` rows
/// (gemm's 16-row f32 tiles for row-major products; 1 for groups), one piece when there are
/// fewer than two blocks per piece.
pub fn row_pieces(rows: usize, block: usize) -> Vec<Range<usize>> {
    let blocks = rows.div_ceil(block);
    let parts = PIECES.clamp(1, (blocks / 2).max(1));
    (0..parts)
        .map(|p| {
            (blocks * p / parts * block).min(rows)..(blocks * (p + 1) / parts * block).min(rows)
        })
        .filter(|r| !r.is_empty())
        .collect()
}

/// `job` on every piece, the first on this thread and the others on the kept helper threads
/// ([`crate::helper_threads::on_pieces`]) when `threads > 1`; the results in piece order either
/// way.
pub fn on_pieces<T: Send>(
    parts: &[Range<usize>],
    threads: usize,
    job: impl Fn(Range<usize>) -> T + Sync,
) -> Vec<T> {
    if threads < 2 || parts.len() < 2 {
        return parts.iter().map(|r| job(r.clone())).collect();
    }
    crate::helper_threads::on_pieces(parts.to_vec(), job)
}

/// `sum += piece`, elementwise (one piece's sums added to the running total, in piece order).
pub fn add_into(sum: &mut [f32], piece: &[f32]) {
    assert_eq!(
        sum.len(),
        piece.len(),
        "a piece's sums have the total's shape"
    );
    sum.iter_mut().zip(piece).for_each(|(s, p)| *s += p);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pieces_cover_the_rows_once_on_block_boundaries() {
        assert_eq!(row_pieces(7, 16), vec![0..7]);
        assert_eq!(row_pieces(100, 16), vec![0..48, 48..100]);
        let p = row_pieces(9760, 16);
        assert_eq!(p.len(), 2);
        assert_eq!(p[0].end % 16, 0);
        assert_eq!(
            (p[0].start, p[0].end, p[1].start, p[1].end),
            (0, p[0].end, p[0].end, 9760)
        );
        assert_eq!(row_pieces(7, 1), vec![0..3, 3..7]);
        assert_eq!(row_pieces(1, 1), vec![0..1]);
        assert!(row_pieces(0, 16).is_empty());
    }

    #[test]
    fn the_results_come_in_piece_order_for_any_thread_count() {
        let parts = row_pieces(64, 16);
        let job = |r: Range<usize>| r.sum::<usize>();
        assert_eq!(on_pieces(&parts, 1, job), on_pieces(&parts, 4, job));
        assert_eq!(
            on_pieces(&parts, 2, job),
            vec![(0..32usize).sum::<usize>(), (32..64usize).sum::<usize>()]
        );
    }
}
