//! Fixed-capacity history of stamped states (arm, hand): the policy looks up the state nearest
//! to each observation time.

/// A ring of the last `N` stamped values, oldest overwritten first.
pub struct StampedRing<T: Copy, const N: usize> {
    items: [(u64, T); N],
    len: usize,
    next: usize,
}

impl<T: Copy, const N: usize> StampedRing<T, N> {
    pub fn new(fill: T) -> Self {
        Self {
            items: [(0, fill); N],
            len: 0,
            next: 0,
        }
    }

    pub fn push(&mut self, stamp_ns: u64, value: T) {
        self.items[self.next] = (stamp_ns, value);
        self.next = (self.next + 1) % N;
        self.len = (self.len + 1).min(N);
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The newest value and its stamp.
    pub fn newest(&self) -> Option<(u64, T)> {
        (self.len > 0).then(|| self.items[(self.next + N - 1) % N])
    }

    /// The value whose stamp is nearest to `stamp_ns` (the newer one on a tie).
    pub fn nearest(&self, stamp_ns: u64) -> Option<(u64, T)> {
        let mut best: Option<(u64, T)> = None;
        for i in 0..self.len {
            let item = self.items[(self.next + N - 1 - i) % N];
            let better = match best {
                None => true,
                Some((s, _)) => item.0.abs_diff(stamp_ns) < s.abs_diff(stamp_ns),
            };
            if better {
                best = Some(item);
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_and_newest_over_a_wrapped_ring() {
        let mut ring = StampedRing::<u32, 4>::new(0);
        assert!(ring.nearest(5).is_none());
        for i in 1..=6u32 {
            ring.push(u64::from(i) * 10, i);
        }
        // Holds 30, 40, 50, 60.
        assert_eq!(ring.newest(), Some((60, 6)));
        assert_eq!(ring.nearest(0), Some((30, 3)));
        assert_eq!(ring.nearest(44), Some((40, 4)));
        assert_eq!(
            ring.nearest(45),
            Some((50, 5)),
            "a tie goes to the newer state"
        );
        assert_eq!(ring.nearest(1000), Some((60, 6)));
    }
}
