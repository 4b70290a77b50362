//! Start-time cuts of a value column: where a `since` falls in each of the column's blocks,
//! found without searching the whole block.
//!
//! A column's blocks are sorted by value, so each holds start times from the whole time range,
//! and a `since` query has to find, in every block, the first entry (in start-time order) that
//! it selects. A binary search over a block's 1 024 start times takes about ten reads, eight of
//! them cache misses, one after the other. With the cuts, a few start times that split the
//! column's entries into intervals of about equal size, each block keeps, per cut, how many of
//! its entries started before it (a row of `u16`s). A query finds the two cuts around `since`
//! once per column; in each block the search is then among the few entries between the two
//! positions of its row (six to twelve of a block's 700 or so in the bench's columns at 1M
//! runs): one read of the row and one or two of the start times.
//!
//! The cuts follow the data: an interval that grows past twice its share of the column is
//! split at its median start time, and when the cuts are [`CUTS_MAX`] the two neighbouring
//! intervals holding fewest entries are merged first. Runs arriving in start-time order (a live
//! fleet) add cuts at the end; runs of every time (an archive) split the intervals they fall in.
//! An interval of equal start times, which no cut can split, is tried again only once it has
//! doubled. Short columns keep no cuts, and a column without cuts is searched as before.
//!
//! Every position is a count of keys ordered by `f64::total_cmp` (a NaN start time as the
//! block's negative NaN, before every cut). The cuts are finite and strictly increasing, so a
//! key before cut `c - 1` is below any `since` above that cut, and a key from cut `c` on is at
//! or above any `since` at or below it (see [`TimeCuts::bracket`]).

/// The most cuts a column keeps: the length of each block's row of positions.
pub(crate) const CUTS_MAX: usize = 128;

/// Columns of fewer entries keep no cuts: a search over their few blocks costs little.
pub(crate) const CUTS_FROM: usize = 8 * 1024;

/// The cuts of one column and, per block, the positions of the cuts in its start-time order.
#[derive(Debug, Default, Clone)]
pub(crate) struct TimeCuts {
    /// The cuts: finite start times, strictly increasing (`total_cmp`).
    cuts: Vec<f64>,
    /// Per interval (`cuts.len() + 1` of them, or none before the first entry), the number of
    /// entries whose start key lies in it: interval `c` from `cuts[c - 1]` (included) to
    /// `cuts[c]` (excluded).
    counts: Vec<u32>,
    /// Per interval, the count it has to pass before a split is tried again (after a split
    /// found no start time to cut it at).
    retry: Vec<u32>,
    /// Per block, [`CUTS_MAX`] slots, the first `cuts.len()` used: slot `c` of block `b`'s
    /// row is the number of its entries whose start key is below `cuts[c]`. Empty while there
    /// are no cuts.
    rows: Vec<u16>,
}

impl TimeCuts {
    /// The cuts, in order.
    #[cfg(test)]
    pub(crate) fn cuts(&self) -> &[f64] {
        &self.cuts
    }

    /// Counts an entry of start key `key` inserted into block `b`; returns its interval.
    pub(crate) fn inserted(&mut self, b: usize, key: f64) -> usize {
        if self.counts.is_empty() {
            self.counts.push(0);
            self.retry.push(0);
        }
        let c = self.interval(key);
        if let Some(n) = self.counts.get_mut(c) {
            *n = n.saturating_add(1);
        }
        let n = self.cuts.len();
        if let Some(row) = self.rows.get_mut(b * CUTS_MAX + c..b * CUTS_MAX + n) {
            for p in row {
                *p = p.saturating_add(1);
            }
        }
        c
    }

    /// The interval of start key `key`: the number of cuts at or below it.
    fn interval(&self, key: f64) -> usize {
        self.cuts.partition_point(|x| x.total_cmp(&key).is_le())
    }

    /// Block `b` was split into `lower` (kept at `b`) and `upper` (now `b + 1`), given as
    /// their start keys in order: their rows are made again.
    pub(crate) fn block_split(&mut self, b: usize, lower: &[f64], upper: &[f64]) {
        if self.cuts.is_empty() {
            return;
        }
        let at = (b + 1) * CUTS_MAX;
        if at > self.rows.len() {
            return; // unreachable: a row per block
        }
        self.rows.splice(at..at, std::iter::repeat_n(0, CUTS_MAX));
        fill_row(&mut self.rows[b * CUTS_MAX..at], lower, &self.cuts);
        fill_row(&mut self.rows[at..at + CUTS_MAX], upper, &self.cuts);
    }

    /// For a `since` of `since`, the index `c` of the first cut at or above it (`<`, as
    /// floats): every entry before its block's position of cut `c - 1` started before
    /// `since`, and every entry from its position of cut `c` on started at or after it (see
    /// [`TimeCuts::range`]). `None` without cuts or for a NaN `since` (which selects nothing).
    pub(crate) fn bracket(&self, since: f64) -> Option<usize> {
        if self.cuts.is_empty() || since.is_nan() {
            return None;
        }
        Some(self.cuts.partition_point(|&x| x < since))
    }

    /// The positions in block `b`'s start-time order (of `len` entries) between which the
    /// first entry selected by a `since` of bracket `c` lies: the positions of cuts `c - 1`
    /// and `c` (0 and `len` past either end).
    pub(crate) fn range(&self, c: usize, b: usize, len: usize) -> (usize, usize) {
        let slot = |k: usize| self.rows.get(b * CUTS_MAX + k).map(|&p| p as usize);
        let lo = match c {
            0 => 0,
            _ => slot(c - 1).unwrap_or(0),
        };
        let hi = if c < self.cuts.len() {
            slot(c).unwrap_or(len)
        } else {
            len
        };
        (lo.min(len), hi.min(len))
    }

    /// After an insert into interval `c` of a column of `len` entries: whether
    /// [`TimeCuts::refine`] would split the interval (its caller then gathers the blocks'
    /// start keys).
    pub(crate) fn wants_split(&self, c: usize, len: usize) -> bool {
        let (Some(&n), Some(&retry)) = (self.counts.get(c), self.retry.get(c)) else {
            return false;
        };
        len >= CUTS_FROM && n as usize > 2 * len / CUTS_MAX && n > retry
    }

    /// Splits interval `c` at its median start time if it holds more than twice its share of
    /// the column's `len` entries (`blocks`: each block's start keys, in order), merging the
    /// two neighbouring intervals holding fewest entries first when the cuts are
    /// [`CUTS_MAX`].
    pub(crate) fn refine(&mut self, c: usize, len: usize, blocks: &[&[f64]]) {
        let rows_ok = self.cuts.is_empty() || self.rows.len() == blocks.len() * CUTS_MAX;
        if !self.wants_split(c, len) || !rows_ok {
            return;
        }
        let mut keys = Vec::with_capacity(self.counts[c] as usize);
        for (b, xs) in blocks.iter().enumerate() {
            let (lo, hi) = self.range(c, b, xs.len());
            let within = xs.get(lo..hi).unwrap_or(&[]);
            keys.extend(within.iter().copied().filter(|x| x.is_finite()));
        }
        let Some(cut) = split_point(&mut keys) else {
            self.retry[c] = self.counts[c].saturating_mul(2);
            return;
        };
        let mut c = c;
        if self.cuts.len() >= CUTS_MAX {
            let merged = self.merge_smallest();
            if c > merged {
                c -= 1;
            }
        }
        self.insert_cut(c, cut, blocks);
    }

    /// Removes the cut between the two neighbouring intervals holding fewest entries; returns
    /// the index of the merged interval.
    fn merge_smallest(&mut self) -> usize {
        let n = self.cuts.len();
        let j = (0..n)
            .min_by_key(|&j| u64::from(self.counts[j]) + u64::from(self.counts[j + 1]))
            .unwrap_or(0);
        for row in self.rows.chunks_exact_mut(CUTS_MAX) {
            row.copy_within(j + 1..n, j);
        }
        self.cuts.remove(j);
        let next = self.counts.remove(j + 1);
        self.counts[j] = self.counts[j].saturating_add(next);
        self.retry.remove(j + 1);
        self.retry[j] = 0;
        j
    }

    /// Adds cut `cut`, which lies strictly inside interval `c`, as cut `c`.
    fn insert_cut(&mut self, c: usize, cut: f64, blocks: &[&[f64]]) {
        let n = self.cuts.len();
        if n == 0 {
            self.rows = vec![0; blocks.len() * CUTS_MAX];
        }
        let mut lower = 0u32;
        for (b, xs) in blocks.iter().enumerate() {
            let (lo, hi) = self.range(c, b, xs.len());
            let within = xs.get(lo..hi).unwrap_or(&[]);
            let pos = lo + within.partition_point(|x| x.total_cmp(&cut).is_lt());
            lower += (pos - lo) as u32;
            let row = &mut self.rows[b * CUTS_MAX..(b + 1) * CUTS_MAX];
            row.copy_within(c..n, c + 1);
            row[c] = pos as u16;
        }
        self.cuts.insert(c, cut);
        let total = self.counts[c];
        self.counts[c] = lower;
        self.counts.insert(c + 1, total.saturating_sub(lower));
        self.retry[c] = 0;
        self.retry.insert(c + 1, 0);
    }

    /// Checks every invariant against the blocks' start keys: the cuts finite and increasing,
    /// each row's positions and each interval's count those of the keys.
    #[cfg(test)]
    pub(crate) fn check(&self, blocks: &[&[f64]]) {
        assert!(self.cuts.iter().all(|c| c.is_finite()));
        assert!(self.cuts.windows(2).all(|w| w[0].total_cmp(&w[1]).is_lt()));
        assert!(self.cuts.len() <= CUTS_MAX);
        if self.cuts.is_empty() {
            return;
        }
        assert_eq!(self.rows.len(), blocks.len() * CUTS_MAX);
        let mut counts = vec![0u32; self.cuts.len() + 1];
        for (b, xs) in blocks.iter().enumerate() {
            assert!(xs.windows(2).all(|w| w[0].total_cmp(&w[1]).is_le()));
            for (c, cut) in self.cuts.iter().enumerate() {
                let pos = xs.partition_point(|x| x.total_cmp(cut).is_lt());
                assert_eq!(
                    self.rows[b * CUTS_MAX + c] as usize,
                    pos,
                    "block {b}, cut {c}"
                );
            }
            for x in xs.iter() {
                counts[self.interval(*x)] += 1;
            }
        }
        assert_eq!(counts, self.counts);
    }
}

/// Sets `row`'s first `cuts.len()` slots to the number of `keys` (in order) below each cut.
fn fill_row(row: &mut [u16], keys: &[f64], cuts: &[f64]) {
    let mut i = 0;
    for (slot, cut) in row.iter_mut().zip(cuts) {
        i += keys[i..].partition_point(|x| x.total_cmp(cut).is_lt());
        *slot = i as u16;
    }
}

/// Where to cut finite start times `keys` (in any order; reordered): their median, or, when
/// the keys below the median all equal it, the smallest key above it, so that both sides hold
/// some. `None` when the keys are all equal (or none).
fn split_point(keys: &mut [f64]) -> Option<f64> {
    if keys.is_empty() {
        return None;
    }
    let mid = keys.len() / 2;
    let (below, &mut median, above) = keys.select_nth_unstable_by(mid, f64::total_cmp);
    if below.iter().any(|x| x.total_cmp(&median).is_lt()) {
        return Some(median);
    }
    above
        .iter()
        .copied()
        .filter(|x| x.total_cmp(&median).is_gt())
        .min_by(f64::total_cmp)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_points_leave_keys_on_both_sides() {
        assert_eq!(split_point(&mut []), None);
        assert_eq!(split_point(&mut [3.0]), None);
        assert_eq!(split_point(&mut [3.0, 3.0, 3.0]), None);
        assert_eq!(split_point(&mut [1.0, 2.0, 3.0, 4.0]), Some(3.0));
        // Below the median, only keys equal to it: the next key up.
        assert_eq!(split_point(&mut [5.0, 5.0, 5.0, 5.0, 7.0, 6.0]), Some(6.0));
        // -0.0 and 0.0 are distinct keys (`total_cmp`).
        assert_eq!(split_point(&mut [0.0, -0.0]), Some(0.0));
    }
}
