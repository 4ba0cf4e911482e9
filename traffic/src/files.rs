//! The CSV files of a traffic run (`string.csv`, `diagram.csv`, `waves.csv`, `ring-samples.csv`): one
//! schema for [`csv`], which writes them from reports, and [`Compared::load`], which reads another
//! model's folder of them back (`genepi traffic --compare DIR`, e.g. the SUMO bridge's Krauss runs).

use crate::error::{Error, Result};
use crate::report::TrafficReport;
use crate::wave::WaveReport;
use std::fmt::Write as _;
use std::path::Path;

/// Columns of `string.csv`: one row per disturbance of a driver and population.
pub const STRING_COLUMNS: &str = "driver,population,amplitude,frequency_hz,head_peak_acceleration,max_ratio,head_to_tail,stable,collisions,min_gap_m,undisturbed_speed_range,ratios";
/// Columns of `diagram.csv`: one row per ring density.
pub const DIAGRAM_COLUMNS: &str =
    "driver,population,density_per_km,vehicles,flow_per_h,mean_speed,speed_spread,collisions";
/// Columns of `waves.csv`: one row per ring of the ring-road experiment.
pub const WAVES_COLUMNS: &str = "driver,population,vehicles,length_m,mean_speed,flow_per_h,speed_spread,min_speed,wave_forms,stop_and_go,gridlock,wave_speed_km_h,collisions";
/// Columns of `ring-samples.csv`: every vehicle's position and speed on each ring, sampled.
pub const SAMPLES_COLUMNS: &str = "driver,population,ring,t,vehicle,position,speed";

/// The text of each CSV file of `reports`, header first.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Csv {
    /// `string.csv`.
    pub string: String,
    /// `diagram.csv`.
    pub diagram: String,
    /// `waves.csv`.
    pub waves: String,
    /// `ring-samples.csv`.
    pub samples: String,
}

/// The CSV files of `reports`.
pub fn csv(reports: &[TrafficReport]) -> Csv {
    let mut s = format!("{STRING_COLUMNS}\n");
    let mut d = format!("{DIAGRAM_COLUMNS}\n");
    let mut w = format!("{WAVES_COLUMNS}\n");
    let mut samples = format!("{SAMPLES_COLUMNS}\n");
    for r in reports {
        let (driver, pop) = (&r.driver, r.population);
        for c in &r.string {
            let ratios: Vec<String> = c.ratios.iter().map(|x| format!("{x:.4}")).collect();
            let _ = writeln!(
                s,
                "{driver},{pop},{},{},{:.3},{:.4},{:.4},{},{},{:.3},{:.3},{}",
                c.amplitude,
                c.frequency_hz,
                c.head_peak_acceleration,
                c.max_ratio,
                c.head_to_tail,
                c.stable,
                c.collisions,
                c.min_gap_m,
                c.undisturbed_speed_range,
                ratios.join(";")
            );
        }
        for p in &r.diagram.points {
            let _ = writeln!(
                d,
                "{driver},{pop},{:.2},{},{:.1},{:.3},{:.3},{}",
                p.density_per_km, p.vehicles, p.flow_per_h, p.mean_speed, p.speed_spread, p.collisions
            );
        }
        for x in &r.waves {
            let _ = writeln!(
                w,
                "{driver},{pop},{},{},{:.3},{:.1},{:.3},{:.3},{},{},{},{},{}",
                x.vehicles,
                x.length_m,
                x.mean_speed,
                x.flow_per_h,
                x.speed_spread,
                x.min_speed,
                x.wave_forms,
                x.stop_and_go,
                x.gridlock,
                x.wave_speed_km_h.map_or(String::new(), |c| format!("{c:.2}")),
                x.collisions
            );
            for p in &x.samples {
                let _ = writeln!(
                    samples,
                    "{driver},{pop},{}x{},{},{},{:.2},{:.3}",
                    x.vehicles, x.length_m, p.t, p.vehicle, p.position, p.speed
                );
            }
        }
    }
    Csv { string: s, diagram: d, waves: w, samples }
}

/// Another model's reading of one disturbance (a row of `string.csv`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ComparedString {
    /// Speed amplitude of the head's disturbance, m/s.
    pub amplitude: f32,
    /// Its frequency, Hz.
    pub frequency_hz: f32,
    /// The largest follower-to-predecessor amplitude ratio.
    pub max_ratio: f32,
    /// The tail's amplitude over the head's.
    pub head_to_tail: f32,
    /// Speed range of the undisturbed platoon, m/s.
    pub undisturbed_speed_range: f32,
    /// The smallest gap, m.
    pub min_gap_m: f32,
    /// Collisions.
    pub collisions: u64,
}

/// A point of another model's diagram (a row of `diagram.csv`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ComparedPoint {
    /// Vehicles per km.
    pub density_per_km: f32,
    /// Vehicles per hour.
    pub flow_per_h: f32,
    /// Mean speed, m/s.
    pub mean_speed: f32,
    /// Collisions.
    pub collisions: u64,
}

/// Another model's ring of the ring-road experiment (a row of `waves.csv`): its reading, without the
/// samples.
#[derive(Debug, Clone, PartialEq)]
pub struct ComparedWave {
    /// Its driver.
    pub driver: String,
    /// Its population.
    pub population: String,
    /// What its ring did.
    pub ring: WaveReport,
}

/// Another model's readings, from a folder of the files above.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Compared {
    /// `(driver, population)` and its string-stability rows, in first-seen order (`string.csv` is
    /// optional).
    pub strings: Vec<((String, String), Vec<ComparedString>)>,
    /// `(driver, population)` and its diagram points, in first-seen order.
    pub diagrams: Vec<((String, String), Vec<ComparedPoint>)>,
    /// The rings, row by row.
    pub waves: Vec<ComparedWave>,
}

fn bad(file: &Path, problem: String) -> Error {
    Error::File { path: file.to_path_buf(), problem }
}

/// The rows of `file`, a CSV file with exactly the columns `header`.
fn rows(file: &Path, header: &str) -> Result<Vec<Vec<String>>> {
    let text = std::fs::read_to_string(file).map_err(|e| bad(file, e.to_string()))?;
    let mut lines = text.lines();
    let first = lines.next().unwrap_or_default();
    if first != header {
        return Err(bad(file, format!("expected the columns `{header}`, found `{first}`")));
    }
    let width = header.split(',').count();
    lines
        .enumerate()
        .filter(|(_, l)| !l.is_empty())
        .map(|(k, l)| {
            let cells: Vec<String> = l.split(',').map(str::to_owned).collect();
            if cells.len() != width {
                return Err(bad(file, format!("line {}: {} cells, expected {width}", k + 2, cells.len())));
            }
            Ok(cells)
        })
        .collect()
}

fn number<T: std::str::FromStr>(file: &Path, column: &str, cell: &str) -> Result<T> {
    cell.parse().map_err(|_| bad(file, format!("column {column}: {cell:?} is not a number")))
}

/// Appends `item` to the entry of `key`, in first-seen order.
fn group<T>(groups: &mut Vec<((String, String), Vec<T>)>, key: (String, String), item: T) {
    match groups.iter_mut().find(|(k, _)| *k == key) {
        Some((_, items)) => items.push(item),
        None => groups.push((key, vec![item])),
    }
}

impl Compared {
    /// Reads `string.csv` (when there is one), `diagram.csv` and `waves.csv` of `dir`.
    pub fn load(dir: &Path) -> Result<Self> {
        let mut c = Compared::default();
        let file = dir.join("string.csv");
        if file.exists() {
            for r in rows(&file, STRING_COLUMNS)? {
                let f = |column: &str, cell: &str| number::<f32>(&file, column, cell);
                let row = ComparedString {
                    amplitude: f("amplitude", &r[2])?,
                    frequency_hz: f("frequency_hz", &r[3])?,
                    max_ratio: f("max_ratio", &r[5])?,
                    head_to_tail: f("head_to_tail", &r[6])?,
                    undisturbed_speed_range: f("undisturbed_speed_range", &r[10])?,
                    min_gap_m: f("min_gap_m", &r[9])?,
                    collisions: number(&file, "collisions", &r[8])?,
                };
                group(&mut c.strings, (r[0].clone(), r[1].clone()), row);
            }
        }
        let file = dir.join("diagram.csv");
        for r in rows(&file, DIAGRAM_COLUMNS)? {
            let point = ComparedPoint {
                density_per_km: number(&file, "density_per_km", &r[2])?,
                flow_per_h: number(&file, "flow_per_h", &r[4])?,
                mean_speed: number(&file, "mean_speed", &r[5])?,
                collisions: number(&file, "collisions", &r[7])?,
            };
            group(&mut c.diagrams, (r[0].clone(), r[1].clone()), point);
        }
        let file = dir.join("waves.csv");
        for r in rows(&file, WAVES_COLUMNS)? {
            let f = |column: &str, cell: &str| number::<f32>(&file, column, cell);
            let flag = |column: &str, cell: &str| {
                cell.parse::<bool>().map_err(|_| bad(&file, format!("column {column}: {cell:?} is not true or false")))
            };
            let ring = WaveReport {
                vehicles: number(&file, "vehicles", &r[2])?,
                length_m: f("length_m", &r[3])?,
                mean_speed: f("mean_speed", &r[4])?,
                flow_per_h: f("flow_per_h", &r[5])?,
                speed_spread: f("speed_spread", &r[6])?,
                min_speed: f("min_speed", &r[7])?,
                wave_forms: flag("wave_forms", &r[8])?,
                stop_and_go: flag("stop_and_go", &r[9])?,
                gridlock: flag("gridlock", &r[10])?,
                wave_speed_km_h: if r[11].is_empty() { None } else { Some(f("wave_speed_km_h", &r[11])?) },
                collisions: number(&file, "collisions", &r[12])?,
                samples: Vec::new(),
            };
            c.waves.push(ComparedWave { driver: r[0].clone(), population: r[1].clone(), ring });
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_models_files_are_read_by_their_columns_and_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("genepi-traffic-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("diagram.csv"),
            format!(
                "{DIAGRAM_COLUMNS}\nkrauss,mixed,20.00,40,1500.0,10.4,0.2,0\nkrauss,mixed,30.00,60,1800.0,8.3,0.5,1\n"
            ),
        )
        .unwrap();
        std::fs::write(
            dir.join("waves.csv"),
            format!("{WAVES_COLUMNS}\nkrauss,mixed,22,230,5.1,400.0,1.2,0.0,true,true,false,-19.50,0\n"),
        )
        .unwrap();
        let c = Compared::load(&dir).unwrap();
        assert!(c.strings.is_empty(), "string.csv is optional");
        let ((driver, population), points) = &c.diagrams[0];
        assert_eq!((driver.as_str(), population.as_str(), points.len()), ("krauss", "mixed", 2));
        assert_eq!(points[1].flow_per_h, 1800.0);
        assert_eq!(points[1].collisions, 1);
        let w = &c.waves[0];
        assert_eq!((w.ring.vehicles, w.ring.verdict(), w.ring.wave_speed_km_h), (22, "stop-and-go", Some(-19.5)));
        std::fs::write(dir.join("waves.csv"), "driver,population\nkrauss,mixed\n").unwrap();
        let e = Compared::load(&dir).unwrap_err().to_string();
        assert!(e.contains("waves.csv") && e.contains("expected the columns"), "{e}");
        std::fs::write(
            dir.join("waves.csv"),
            format!("{WAVES_COLUMNS}\nkrauss,mixed,22,230,fast,400.0,1.2,0.0,true,true,false,,0\n"),
        )
        .unwrap();
        let e = Compared::load(&dir).unwrap_err().to_string();
        assert!(e.contains("column mean_speed: \"fast\" is not a number"), "{e}");
        std::fs::write(
            dir.join("waves.csv"),
            format!("{WAVES_COLUMNS}\nkrauss,mixed,22,230,5.1,400.0,1.2,0.0,yes,true,false,,0\n"),
        )
        .unwrap();
        let e = Compared::load(&dir).unwrap_err().to_string();
        assert!(e.contains("column wave_forms: \"yes\" is not true or false"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
