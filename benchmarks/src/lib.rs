//! Criterion benchmarks of genepi's two hot loops, in `benches/`: the simulator's vehicle-decisions per
//! second (`cargo bench -p genepi-benches --bench segment`) and the learner's D4PG step
//! (`cargo bench -p genepi-benches --bench step`). `genepi bench` measures the same and more from the
//! binary; docs/BENCHMARKS.md has the figures. This library is empty: it only gives the package a target.
