//! An append-only sequence whose snapshots cost almost nothing: what lets a statistics query
//! run on the runs collected so far while new runs keep arriving.
//!
//! Items live in segments of [`SEGMENT`] items. A full segment is sealed: frozen behind an
//! `Arc`, never written again. A [`Snapshot`] shares every sealed segment (one reference count
//! each) and copies the open one (fewer than [`SEGMENT`] items): O(n / 256 + 256) however many
//! items there are, so a lock held for a snapshot is held for microseconds, and the query
//! runs on the snapshot after the lock is released.

use std::sync::Arc;

/// Items per segment.
pub const SEGMENT: usize = 256;

/// An append-only sequence of `T` (see the module doc).
#[derive(Debug, Clone)]
pub struct AppendLog<T> {
    sealed: Vec<Arc<[T]>>,
    open: Vec<T>,
}

impl<T> Default for AppendLog<T> {
    fn default() -> Self {
        AppendLog {
            sealed: Vec::new(),
            open: Vec::with_capacity(SEGMENT),
        }
    }
}

impl<T> AppendLog<T> {
    /// Appends an item.
    pub fn push(&mut self, item: T) {
        self.open.push(item);
        if self.open.len() == SEGMENT {
            let full = std::mem::replace(&mut self.open, Vec::with_capacity(SEGMENT));
            self.sealed.push(Arc::from(full));
        }
    }

    /// Number of items.
    pub fn len(&self) -> usize {
        self.sealed.len() * SEGMENT + self.open.len()
    }

    /// Whether there is no item.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The `i`-th item appended.
    pub fn get(&self, i: usize) -> Option<&T> {
        match self.sealed.get(i / SEGMENT) {
            Some(segment) => segment.get(i % SEGMENT),
            None => self.open.get(i - self.sealed.len() * SEGMENT),
        }
    }

    /// The items in the order they were appended.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &T> + Clone + '_ {
        items(self.segments(), self.len())
    }

    /// The items as consecutive slices, in order.
    pub fn segments(&self) -> impl Iterator<Item = &[T]> + Clone + '_ {
        self.sealed
            .iter()
            .map(|s| &s[..])
            .chain(std::iter::once(&self.open[..]).filter(|s| !s.is_empty()))
    }
}

impl<T: Clone> AppendLog<T> {
    /// The items so far, shared: O(n / [`SEGMENT`] + [`SEGMENT`]).
    pub fn snapshot(&self) -> Snapshot<T> {
        let mut segments = self.sealed.clone();
        if !self.open.is_empty() {
            segments.push(Arc::from(self.open.clone()));
        }
        Snapshot { segments }
    }
}

/// The items of an [`AppendLog`] when the snapshot was taken, immutable, shared.
#[derive(Debug, Clone)]
pub struct Snapshot<T> {
    /// Every segment holds [`SEGMENT`] items but the last.
    segments: Vec<Arc<[T]>>,
}

impl<T> Default for Snapshot<T> {
    fn default() -> Self {
        Snapshot {
            segments: Vec::new(),
        }
    }
}

impl<T> Snapshot<T> {
    /// Number of items.
    pub fn len(&self) -> usize {
        match self.segments.last() {
            Some(last) => (self.segments.len() - 1) * SEGMENT + last.len(),
            None => 0,
        }
    }

    /// Whether there is no item.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The `i`-th item.
    pub fn get(&self, i: usize) -> Option<&T> {
        self.segments.get(i / SEGMENT)?.get(i % SEGMENT)
    }

    /// The items, in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &T> + Clone + '_ {
        items(self.segments(), self.len())
    }

    /// The items as consecutive slices, in order.
    pub fn segments(&self) -> impl Iterator<Item = &[T]> + Clone + '_ {
        self.segments.iter().map(|s| &s[..])
    }
}

/// The items of `segments` (consecutive slices holding `len` items in all), one by one.
fn items<'a, T: 'a>(
    segments: impl Iterator<Item = &'a [T]> + Clone,
    len: usize,
) -> impl ExactSizeIterator<Item = &'a T> + Clone {
    ExactLen {
        inner: segments.flatten(),
        left: len,
    }
}

/// An iterator whose number of items is known.
#[derive(Clone)]
struct ExactLen<I> {
    inner: I,
    left: usize,
}

impl<I: Iterator> Iterator for ExactLen<I> {
    type Item = I::Item;

    fn next(&mut self) -> Option<I::Item> {
        let item = self.inner.next()?;
        self.left = self.left.saturating_sub(1);
        Some(item)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        (self.left, Some(self.left))
    }
}

impl<I: Iterator> ExactSizeIterator for ExactLen<I> {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshots_keep_what_was_there_and_share_the_sealed_segments() {
        let mut log = AppendLog::default();
        for i in 0..(3 * SEGMENT + 7) {
            log.push(i);
        }
        let snap = log.snapshot();
        for i in 0..SEGMENT {
            log.push(10_000 + i);
        }
        assert_eq!(snap.len(), 3 * SEGMENT + 7);
        assert_eq!(log.len(), 4 * SEGMENT + 7);
        assert!(snap.iter().copied().eq(0..3 * SEGMENT + 7));
        assert_eq!(snap.iter().len(), snap.len());
        assert_eq!(log.iter().len(), log.len());
        assert_eq!(snap.get(3 * SEGMENT + 6), Some(&(3 * SEGMENT + 6)));
        assert_eq!(snap.get(3 * SEGMENT + 7), None);
        assert_eq!(log.get(3 * SEGMENT + 7), Some(&10_000));
        assert_eq!(log.get(4 * SEGMENT + 7), None);
        assert!(log
            .iter()
            .take(3 * SEGMENT + 7)
            .copied()
            .eq(0..3 * SEGMENT + 7));
        // The first three segments are the same memory in both.
        assert!(Arc::ptr_eq(&snap.segments[0], &log.snapshot().segments[0]));
        let empty: AppendLog<u8> = AppendLog::default();
        assert!(empty.is_empty() && empty.snapshot().is_empty());
        assert_eq!(empty.snapshot().get(0), None);
        assert_eq!(log.segments().map(<[usize]>::len).sum::<usize>(), log.len());
    }
}
