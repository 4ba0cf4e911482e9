//! Plain-text tables for the terminal: a header row and right-aligned columns.

use genepi_sim::EpisodeMetrics;
use std::fmt::Write;

/// A table being built row by row.
#[derive(Debug, Clone, Default)]
pub struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    /// A table with these column names.
    pub fn new<S: Into<String>>(header: impl IntoIterator<Item = S>) -> Self {
        Self { header: header.into_iter().map(Into::into).collect(), rows: Vec::new() }
    }

    /// Appends a row (missing cells are blank, extra cells are an error of the caller).
    pub fn row<S: Into<String>>(&mut self, cells: impl IntoIterator<Item = S>) {
        let row: Vec<String> = cells.into_iter().map(Into::into).collect();
        debug_assert!(row.len() <= self.header.len(), "row longer than the header");
        self.rows.push(row);
    }

    /// The table with a row per item of `items`, its cells from `cells`.
    pub fn with_rows<T, C, S>(mut self, items: impl IntoIterator<Item = T>, mut cells: impl FnMut(T) -> C) -> Self
    where
        C: IntoIterator<Item = S>,
        S: Into<String>,
    {
        for item in items {
            self.row(cells(item));
        }
        self
    }

    /// Rows so far.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// True without rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The table as aligned text, first column left-aligned, the others right-aligned.
    pub fn render(&self) -> String {
        let cols = self.header.len();
        let mut width: Vec<usize> = self.header.iter().map(|h| h.chars().count()).collect();
        for r in &self.rows {
            for (k, c) in r.iter().enumerate().take(cols) {
                width[k] = width[k].max(c.chars().count());
            }
        }
        let mut out = String::new();
        let line = |out: &mut String, cells: &[String]| {
            for (k, w) in width.iter().enumerate() {
                let c = cells.get(k).map(String::as_str).unwrap_or("");
                let pad = w - c.chars().count();
                if k > 0 {
                    out.push_str("  ");
                }
                if k == 0 {
                    let _ = write!(out, "{c}{}", " ".repeat(pad));
                } else {
                    let _ = write!(out, "{}{c}", " ".repeat(pad));
                }
            }
            out.push('\n');
        };
        line(&mut out, &self.header);
        let rule: Vec<String> = width.iter().map(|w| "-".repeat(*w)).collect();
        line(&mut out, &rule);
        for r in &self.rows {
            line(&mut out, r);
        }
        out
    }

    /// The table as GitHub markdown (pipes inside cells escaped).
    pub fn markdown(&self) -> String {
        let line = |cells: &[String]| {
            let cells: Vec<String> = cells.iter().map(|c| c.replace('|', "\\|")).collect();
            format!("| {} |\n", cells.join(" | "))
        };
        let mut out = line(&self.header);
        out.push_str(&format!("|{}\n", "---|".repeat(self.header.len())));
        for r in &self.rows {
            out.push_str(&line(r));
        }
        out
    }
}

/// `Some(x)` with `digits` decimals, `None` as a dash.
pub fn opt(x: Option<f32>, digits: usize) -> String {
    x.map_or_else(|| "-".to_owned(), |v| format!("{v:.digits$}"))
}

/// Per-agent metrics of an episode.
pub fn agent_table(m: &EpisodeMetrics) -> Table {
    Table::new([
        "agent",
        "v* m/s",
        "δ",
        "score",
        "trip s",
        "collisions",
        "|v-v*| m/s",
        "ER>δ",
        "min TTC s",
        "mean THW s",
    ])
    .with_rows(&m.agents, |a| {
        [
            a.agent.to_string(),
            format!("{:.2}", a.desired_speed),
            format!("{:.2}", a.risk_threshold),
            format!("{:.3}", a.score),
            format!("{:.1}", a.trip_time_s),
            a.collisions.to_string(),
            format!("{:.2}", a.mean_abs_speed_error),
            format!("{:.1}%", 100.0 * a.share_over_risk),
            opt(a.min_ttc_s, 1),
            opt(a.mean_thw_s, 2),
        ]
    })
}

/// Per-segment metrics of an episode, with the mean and worst agent scores.
pub fn segment_table(m: &EpisodeMetrics) -> Table {
    let s = &m.segment;
    let mut t = Table::new(["segment", "value"]);
    t.row(["mean speed (m/s)".to_owned(), format!("{:.2}", s.mean_speed)]);
    t.row(["throughput (veh/h)".to_owned(), format!("{:.0}", s.throughput_per_hour)]);
    t.row(["collisions".to_owned(), s.collisions.to_string()]);
    t.row(["duration (s)".to_owned(), format!("{:.1}", s.duration_s)]);
    t.row(["agent decisions".to_owned(), s.agent_decisions.to_string()]);
    t.row(["clamped actions".to_owned(), s.clamped_actions.to_string()]);
    t.row(["mean agent score".to_owned(), format!("{:.3}", m.mean_score())]);
    t.row(["worst agent score".to_owned(), format!("{:.3}", m.worst_score())]);
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aligns_columns() {
        let mut t = Table::new(["agent", "score"]);
        t.row(["0", "0.95"]);
        t.row(["10", "-1.00"]);
        assert_eq!(t.render(), "agent  score\n-----  -----\n0       0.95\n10     -1.00\n");
        assert!(t.markdown().starts_with("| agent | score |\n|---|---|\n| 0 | 0.95 |"));
        let mut p = Table::new(["mean |v − v*|"]);
        p.row(["1"]);
        assert!(p.markdown().starts_with("| mean \\|v − v*\\| |"), "{}", p.markdown());
        assert_eq!(opt(None, 2), "-");
        assert_eq!(opt(Some(1.234), 1), "1.2");
    }
}
