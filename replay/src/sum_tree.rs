//! A sum tree over item slots: O(log n) priority updates and proportional draws.

/// Binary tree whose leaves are slot priorities and whose inner nodes hold the sums below them.
#[derive(Debug, Clone)]
pub struct SumTree {
    /// Leaves start at `leaves`; node 1 is the root; `nodes[0]` is unused.
    nodes: Vec<f64>,
    leaves: usize,
}

impl SumTree {
    /// A tree of `capacity` zero leaves.
    pub fn new(capacity: usize) -> Self {
        let leaves = capacity.max(1).next_power_of_two();
        Self { nodes: vec![0.0; 2 * leaves], leaves }
    }

    /// Sum of every leaf.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// Leaf `slot`.
    pub fn get(&self, slot: usize) -> f64 {
        self.nodes[self.leaves + slot]
    }

    /// Sets leaf `slot` to `value` (≥ 0) and updates the sums above it.
    pub fn set(&mut self, slot: usize, value: f64) {
        let mut i = self.leaves + slot;
        self.nodes[i] = value;
        while i > 1 {
            i /= 2;
            self.nodes[i] = self.nodes[2 * i] + self.nodes[2 * i + 1];
        }
    }

    /// The slot whose cumulative range contains `u ∈ [0, total)`; never a zero leaf while the total is
    /// positive.
    pub fn find(&self, u: f64) -> usize {
        let mut u = u.clamp(0.0, self.total());
        let mut i = 1;
        while i < self.leaves {
            let left = 2 * i;
            // Go right only where there is mass: rounding can leave u at the very edge.
            if u < self.nodes[left] || self.nodes[left + 1] <= 0.0 {
                i = left;
            } else {
                u -= self.nodes[left];
                i = left + 1;
            }
        }
        i - self.leaves
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_and_finds() {
        let mut t = SumTree::new(5);
        for (s, p) in [(0, 1.0), (1, 0.0), (2, 3.0), (3, 2.0), (4, 4.0)] {
            t.set(s, p);
        }
        assert_eq!(t.total(), 10.0);
        assert_eq!(t.find(0.5), 0);
        assert_eq!(t.find(1.0), 2);
        assert_eq!(t.find(3.99), 2);
        assert_eq!(t.find(4.0), 3);
        assert_eq!(t.find(9.999), 4);
        assert_eq!(t.find(10.0), 4, "the upper edge still lands on mass");
        t.set(4, 0.0);
        assert_eq!(t.find(6.0), 3, "no zero leaf even at the edge");
        assert_eq!(t.get(2), 3.0);
    }
}
