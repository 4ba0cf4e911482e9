//! observe() (every layout) and the safety envelope over arbitrary driver states: never panic, and every state the policy service accepts
//! (finite, non-negative speeds and gaps, positive motivations) gives finite features.
#![no_main]

use genepi_policy::service::driver_state;
use genepi_proto::pb;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let f: Vec<f32> = data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let at = |i: usize| f.get(i).copied().unwrap_or(0.0);
    let zones = (at(0).to_bits() % 5) as usize;
    let leaders = (at(1).to_bits() % 3) as usize;
    let d = pb::DriverState {
        speed: at(2),
        desired_speed: at(3),
        risk_threshold: at(4),
        zone_speeds: (0..zones).map(|k| at(5 + k)).collect(),
        leaders: (0..leaders).map(|k| pb::Leader { gap: at(9 + 2 * k), speed: at(10 + 2 * k) }).collect(),
        speed_limit: (at(13).to_bits() % 2 == 0).then(|| at(14)),
    };
    match driver_state(0, &d, 36.11) {
        Ok(s) => {
            for layout in genepi_sim::Layout::ALL {
                let o = genepi_sim::observe(&s, layout);
                assert!(o.iter().all(|v| v.is_finite()), "{s:?} gives {o:?} in layout {layout}");
            }
            let e = genepi_sim::SafetyConfig::default().envelope(0.5, 5.0).expect("on by default");
            let (u, _) = e.cap(&s, 1.0);
            assert!((-1.0..=1.0).contains(&u), "{s:?}: the envelope gave {u}");
        }
        Err(e) => assert_eq!(e.code(), tonic::Code::InvalidArgument),
    }
});
