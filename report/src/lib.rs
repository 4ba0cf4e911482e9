//! What `genepi` prints and draws, apart from the commands that measure it: terminal and markdown
//! tables, the live display of `genepi train`, and PNG figures (plotters). The command line
//! (`genepi-cli`) parses flags, runs the measurement in the crate that owns it and hands the result
//! here; nothing here measures, trains or reads a run folder.
//!
//! # Layout
//! - [`table`]: aligned text and markdown tables, and the episode tables of `sim` and `eval`.
//! - [`figure`]: time–space diagrams, time series and line charts, with their colours.
//! - [`progress`]: the live display of `genepi train` (its line: throughput, the latest round, what the
//!   run waits for next); [`summary`]: what `train` and `launch` print at the end.
//! - [`episodes`]: `genepi eval`'s tables and figures (episodes, readings, ring and platoon lanes).
//! - [`traffic`]: `genepi traffic`'s summary tables and figures.
//! - [`drive_test`]: the driving test's report and its case figures.
//! - [`bench`], [`scalability`]: `genepi bench`'s tables, and `genepi report`'s Table 2 and Figure 6 of a
//!   bench folder.
//! - [`status`]: `genepi status`'s JSON of a learner or a shard; [`policy`]: what `genepi export` says of
//!   the model it wrote.

pub mod bench;
pub mod drive_test;
pub mod episodes;
pub mod figure;
pub mod policy;
pub mod progress;
pub mod scalability;
pub mod status;
pub mod summary;
pub mod table;
pub mod traffic;
