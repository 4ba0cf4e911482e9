//! How a run's agents spread over segments.

/// Sizes of the segments that hold `agents` agents with at most `max_per_segment` each, as even as
/// possible (250 agents at 100: 84, 83, 83).
pub fn segment_sizes(agents: usize, max_per_segment: usize) -> Vec<usize> {
    let max = max_per_segment.max(1);
    let k = agents.div_ceil(max).max(1);
    (0..k).map(|i| agents / k + usize::from(i < agents % k)).collect()
}

/// Seed of segment `i` of a run seeded with `seed` (SplitMix64).
pub fn segment_seed(seed: u64, i: usize) -> u64 {
    genepi_policy::policy_seed(seed ^ 0x5EC7_0000_0000_0000, i)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn even_split() {
        assert_eq!(segment_sizes(10, 100), vec![10]);
        assert_eq!(segment_sizes(250, 100), vec![84, 83, 83]);
        assert_eq!(segment_sizes(1000, 100), vec![100; 10]);
        assert_eq!(segment_sizes(3, 2), vec![2, 1]);
        assert_ne!(segment_seed(1, 0), segment_seed(1, 1));
    }
}
