//! Conversions of the acting side's results to the wire.

use genepi_proto::pb;
use genepi_sim::EpisodeMetrics;

/// The wire form of an episode's metrics.
pub fn episode_to_proto(m: &EpisodeMetrics) -> pb::EpisodeMetrics {
    pb::EpisodeMetrics {
        agents: m
            .agents
            .iter()
            .map(|a| pb::AgentMetrics {
                agent_id: a.agent,
                score: a.score,
                trip_time_s: a.trip_time_s,
                collisions: a.collisions,
                mean_abs_speed_error: a.mean_abs_speed_error,
                share_over_risk: a.share_over_risk,
                min_ttc_s: a.min_ttc_s,
                mean_thw_s: a.mean_thw_s,
                decisions: a.decisions,
                desired_speed: a.desired_speed,
                risk_threshold: a.risk_threshold,
                exited: a.exited,
                clamped_actions: a.clamped_actions,
            })
            .collect(),
        segment: Some(pb::SegmentMetrics {
            mean_speed: m.segment.mean_speed,
            throughput_per_hour: m.segment.throughput_per_hour,
            collisions: m.segment.collisions,
            duration_s: m.segment.duration_s,
            decisions: m.segment.decisions,
            clamped_actions: m.segment.clamped_actions,
        }),
    }
}
