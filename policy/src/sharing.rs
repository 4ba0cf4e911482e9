//! How agents map to policies: `shared` (GENEPI: one policy for every agent) or `individual` (the
//! paper's decentralized baseline: one per agent), each policy's replay table and seed.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// How agents map to policies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sharing {
    /// One policy for every agent (GENEPI).
    Shared,
    /// One policy per agent (the decentralized baseline).
    Individual,
}

impl Sharing {
    /// Policies in a set for `agents` agents.
    pub fn policies(self, agents: usize) -> usize {
        match self {
            Sharing::Shared => 1,
            Sharing::Individual => agents,
        }
    }

    /// The policy of agent `agent`.
    pub fn policy_of(self, agent: usize) -> usize {
        match self {
            Sharing::Shared => 0,
            Sharing::Individual => agent,
        }
    }

    /// The replay table that holds policy `k`'s transitions: `shared`, or `agent-<k>`.
    pub fn table_name(self, k: usize) -> String {
        match self {
            Sharing::Shared => "shared".to_owned(),
            Sharing::Individual => format!("agent-{k}"),
        }
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Sharing::Shared => "shared",
            Sharing::Individual => "individual",
        }
    }
}

impl fmt::Display for Sharing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Sharing {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "shared" => Ok(Sharing::Shared),
            "individual" => Ok(Sharing::Individual),
            _ => Err(Error::Input(format!("unknown sharing {s:?} (expected shared or individual)"))),
        }
    }
}

/// Seed of policy `k` of a set seeded with `seed` (SplitMix64 of both).
pub fn policy_seed(seed: u64, k: usize) -> u64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(k as u64 + 1));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
