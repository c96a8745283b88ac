//! Counting lost messages from `seq` gaps, per corner.

use roadprof_proto::MAX_CORNERS;

/// Per-corner `seq` bookkeeping of one input stream.
#[derive(Debug, Clone, Default)]
pub struct SeqTracker {
    next: [Option<u64>; MAX_CORNERS],
    /// Messages missing between received ones (gaps), per corner.
    pub lost: [u64; MAX_CORNERS],
    /// Times `seq` went backwards (the upstream restarted or a new drive began), per corner.
    pub restarts: [u64; MAX_CORNERS],
}

impl SeqTracker {
    /// Records `seq` on `corner`; returns the size of the gap before it (0 if none).
    pub fn observe(&mut self, corner: usize, seq: u64) -> u64 {
        let Some(slot) = self.next.get_mut(corner) else {
            return 0;
        };
        let gap = match *slot {
            Some(n) if seq > n => seq - n,
            Some(n) if seq < n => {
                self.restarts[corner] += 1;
                0
            }
            _ => 0,
        };
        self.lost[corner] += gap;
        *slot = Some(seq.saturating_add(1));
        gap
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_and_restarts() {
        let mut t = SeqTracker::default();
        for s in [5, 6, 7, 10, 11] {
            t.observe(1, s);
        }
        assert_eq!(t.lost[1], 2);
        assert_eq!(t.observe(1, 0), 0);
        assert_eq!(t.restarts[1], 1);
        assert_eq!(t.observe(1, 1), 0);
        assert_eq!(t.lost, [0, 2, 0, 0]);
        assert_eq!(t.observe(9, 1), 0);
    }
}
