//! The milestones of a run, by name: evaluation rounds carry them on the wire
//! (`EvaluationReport.milestones`), run folders in file names (`policy-<milestone>.safetensors`) and in
//! `summary.json`. The names are the serialised form everywhere. Each milestone's rule is here too, the
//! one copy that the evaluator (claiming) and the learner (judging) apply.

use std::fmt;
use std::str::FromStr;

/// A milestone, in the order a run reaches them (docs/ROAD.md, "What converged means", "Qualified").
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Milestone {
    /// Every evaluation seed's mean score at the bar with no collision.
    Converged,
    /// Converged, and the discrimination checks pass.
    Discriminated,
    /// Converged, discriminates, and passes the whole driving test.
    Qualified,
}

impl Milestone {
    /// Every milestone, in the order a run reaches them.
    pub const ALL: [Milestone; 3] = [Milestone::Converged, Milestone::Discriminated, Milestone::Qualified];

    /// Its name: `converged`, `discriminated` or `qualified`.
    pub const fn name(self) -> &'static str {
        match self {
            Milestone::Converged => "converged",
            Milestone::Discriminated => "discriminated",
            Milestone::Qualified => "qualified",
        }
    }

    /// The milestone called `name`, if one is.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The rule of [`Milestone::Converged`] for one round: at least one seed, and every seed's episode
    /// collision-free with a mean agent score of at least `pass_score` (docs/ROAD.md).
    pub fn converges(seed_mean_score: &[f32], seed_collisions: &[u32], pass_score: f32) -> bool {
        !seed_mean_score.is_empty()
            && seed_mean_score.len() == seed_collisions.len()
            && seed_mean_score.iter().zip(seed_collisions).all(|(&m, &c)| c == 0 && m >= pass_score)
    }

    /// The rule of [`Milestone::Discriminated`]: converged (at this round or before) and the
    /// discrimination checks passed.
    pub fn discriminates(converged: bool, checks_passed: bool) -> bool {
        converged && checks_passed
    }

    /// The rule of [`Milestone::Qualified`]: converged and discriminated (at this round or before), every
    /// bar of the state probes met, and no collision of any kind in the closed-loop cases.
    pub fn qualifies(converged: bool, discriminated: bool, probes_passed: bool, drive_collisions: u32) -> bool {
        converged && discriminated && probes_passed && drive_collisions == 0
    }
}

impl fmt::Display for Milestone {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Milestone {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::from_name(s).ok_or_else(|| format!("`{s}` is not a milestone (converged, discriminated, qualified)"))
    }
}

impl serde::Serialize for Milestone {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Milestone {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_order_is_the_order_reached() {
        for m in Milestone::ALL {
            assert_eq!(m.name().parse::<Milestone>(), Ok(m));
            assert_eq!(m.to_string(), m.name());
        }
        assert!(Milestone::Converged < Milestone::Discriminated && Milestone::Discriminated < Milestone::Qualified);
        assert!("training".parse::<Milestone>().unwrap_err().contains("not a milestone"));
    }
}
