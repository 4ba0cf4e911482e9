//! How a run's agents spread over segments.

use crate::error::Result;
use genepi_sim::{Segment, SegmentConfig};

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

/// The segments of `agents` agents, the first one's global id `first_agent`, at most
/// `max_per_segment` vehicles each ([`segment_sizes`]), segment i seeded with
/// [`segment_seed`]`(seed, i)`; `config(size)` gives a segment's config, whose vehicle count is then set
/// to `size`. Returns the segments and the global id of each one's slot 0.
pub fn build_segments(
    agents: usize,
    max_per_segment: usize,
    first_agent: u32,
    seed: u64,
    mut config: impl FnMut(usize) -> SegmentConfig,
) -> Result<(Vec<Segment>, Vec<u32>)> {
    let mut segments = Vec::new();
    let mut offsets = Vec::new();
    let mut next = first_agent;
    for (i, size) in segment_sizes(agents, max_per_segment).into_iter().enumerate() {
        let mut c = config(size);
        c.traffic.vehicles = size;
        segments.push(Segment::new(c, segment_seed(seed, i))?);
        offsets.push(next);
        next += size as u32;
    }
    Ok((segments, offsets))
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

    #[test]
    fn segments_carry_their_sizes_and_offsets() {
        let (segs, offsets) = build_segments(250, 100, 1000, 3, |_| SegmentConfig::default()).unwrap();
        let sizes: Vec<usize> = segs.iter().map(Segment::agents).collect();
        assert_eq!((sizes, offsets), (vec![84, 83, 83], vec![1000, 1084, 1167]));
    }
}
