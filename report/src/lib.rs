//! What `genepi` prints and draws, apart from the commands that measure it: terminal and markdown
//! tables, the live display of `genepi train`, and PNG figures (plotters). The command line
//! (`genepi-cli`) parses flags, runs the measurement in the crate that owns it and hands the result
//! here; nothing here measures, trains or reads a run folder.
//!
//! # Layout
//! - [`table`]: aligned text and markdown tables, and the episode tables of `sim` and `eval`.
//! - [`figure`]: time–space diagrams, time series and line charts, with their colours.
//! - [`out`]: a command's output folder ([`out::OutDir`]) and the files it writes, each written whole,
//!   its path in every error.
//! - [`progress`]: the live display of `genepi train` (its line: throughput, the latest round, what the
//!   run waits for next); [`summary`]: what `train` and `launch` print at the end.
//! - [`episodes`]: `genepi eval`'s tables and figures (episodes, readings, ring and platoon lanes).
//! - [`traffic`]: `genepi traffic`'s summary tables and figures.
//! - [`drive_test`]: the driving test's report and its case figures.
//! - [`bench`], [`scalability`]: `genepi bench`'s tables, and `genepi report`'s Table 2 and Figure 6 of a
//!   bench folder.
//! - [`status`]: `genepi status`'s JSON of a learner or a shard; [`policy`]: what `genepi export` says of
//!   the model it wrote; [`error_text`]: an error with its causes, as the binary prints it.

pub mod bench;
pub mod drive_test;
pub mod episodes;
pub mod figure;
pub mod out;
pub mod policy;
pub mod progress;
pub mod scalability;
pub mod status;
pub mod summary;
pub mod table;
pub mod traffic;

/// `e` and each of its causes that its message does not already give (genepi's errors say their cause
/// in their message and also return it as their `source()`; contexts added on top do not).
pub fn error_text(e: &(dyn std::error::Error + 'static)) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let said = c.to_string();
        if !text.contains(&said) {
            text.push_str(": ");
            text.push_str(&said);
        }
        cause = c.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::error_text;

    #[derive(Debug)]
    struct Wrapped(&'static str, Option<Box<Wrapped>>);
    impl std::fmt::Display for Wrapped {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(self.0)
        }
    }
    impl std::error::Error for Wrapped {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            self.1.as_deref().map(|w| w as _)
        }
    }

    #[test]
    fn causes_are_added_once_and_only_when_the_message_lacks_them() {
        let inner = Wrapped("disk full", None);
        let says_it = Wrapped("writing a.csv: disk full", Some(Box::new(inner)));
        assert_eq!(error_text(&says_it), "writing a.csv: disk full");
        let context = Wrapped("--out runs/x", Some(Box::new(says_it)));
        assert_eq!(error_text(&context), "--out runs/x: writing a.csv: disk full");
    }
}
