//! Closed-form references: IDM's equilibrium (its fundamental diagram and capacity) and the linear
//! string-stability criterion of any car-following model (Treiber & Kesting, *Traffic Flow Dynamics*,
//! 2013, ch. 15; Wilson & Ward 2011).

use genepi_sim::Idm;

/// IDM's equilibrium gap at speed `v` for desired speed `v0`: `s_e(v) = (s0 + v·T) / √(1 − (v/v0)^δ)`, m.
pub fn idm_equilibrium_gap(idm: &Idm, v0: f64, v: f64) -> f64 {
    let free = 1.0 - (v / v0).powf(idm.exponent as f64);
    (idm.min_gap_m as f64 + v * idm.time_headway_s as f64) / free.max(1e-12).sqrt()
}

/// A point of a fundamental diagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Equilibrium {
    /// Speed, m/s.
    pub speed: f64,
    /// Density, vehicles per km.
    pub density_per_km: f64,
    /// Flow, vehicles per hour.
    pub flow_per_h: f64,
}

/// IDM's equilibrium at speed `v` with vehicles `vehicle_length_m` long.
pub fn idm_equilibrium(idm: &Idm, v0: f64, vehicle_length_m: f64, v: f64) -> Equilibrium {
    let spacing = idm_equilibrium_gap(idm, v0, v) + vehicle_length_m;
    Equilibrium { speed: v, density_per_km: 1000.0 / spacing, flow_per_h: 3600.0 * v / spacing }
}

/// The equilibrium of highest flow (IDM's capacity), searched over speeds to 1 mm/s.
pub fn idm_capacity(idm: &Idm, v0: f64, vehicle_length_m: f64) -> Equilibrium {
    let flow = |v: f64| idm_equilibrium(idm, v0, vehicle_length_m, v).flow_per_h;
    // The flow is unimodal in v on (0, v0): golden-section search.
    let (mut a, mut b) = (0.0, v0 * (1.0 - 1e-9));
    let g = (5f64.sqrt() - 1.0) / 2.0;
    while b - a > 1e-3 {
        let (c, d) = (b - g * (b - a), a + g * (b - a));
        if flow(c) > flow(d) { b = d } else { a = c }
    }
    idm_equilibrium(idm, v0, vehicle_length_m, 0.5 * (a + b))
}

/// The partial derivatives of a car-following model `accel(gap, speed, leader_speed)` at the steady
/// state `(s, v, v)`: `(f_s, f_v, f_Δv)` with `Δv = leader speed − speed` (so `f_v` moves the own speed at
/// a fixed speed difference).
pub fn partials(accel: impl Fn(f64, f64, f64) -> f64, s: f64, v: f64) -> (f64, f64, f64) {
    let h = 1e-4;
    let f_s = (accel(s + h, v, v) - accel(s - h, v, v)) / (2.0 * h);
    let f_v = (accel(s, v + h, v + h) - accel(s, v - h, v - h)) / (2.0 * h);
    let f_dv = (accel(s, v, v + h) - accel(s, v, v - h)) / (2.0 * h);
    (f_s, f_v, f_dv)
}

/// The linear string-stability criterion `f_v²/2 − f_Δv·f_v − f_s`: a platoon at this steady state damps
/// every small disturbance when it is ≥ 0 (continuous time, no reaction delay).
pub fn string_criterion((f_s, f_v, f_dv): (f64, f64, f64)) -> f64 {
    f_v * f_v / 2.0 - f_dv * f_v - f_s
}

/// `|G(iω)|`: how much one follower amplifies a speed oscillation of its leader at `omega` rad/s in the
/// linearised model, `G(λ) = (f_s + f_Δv·λ) / (λ² + (f_Δv − f_v)·λ + f_s)`.
pub fn amplification((f_s, f_v, f_dv): (f64, f64, f64), omega: f64) -> f64 {
    let (num_re, num_im) = (f_s, f_dv * omega);
    let (den_re, den_im) = (f_s - omega * omega, (f_dv - f_v) * omega);
    ((num_re * num_re + num_im * num_im) / (den_re * den_re + den_im * den_im)).sqrt()
}

/// IDM's acceleration at `(gap, speed, leader_speed)` for desired speed `v0` (without the road's limit).
pub fn idm_accel(idm: &Idm, v0: f64) -> impl Fn(f64, f64, f64) -> f64 + '_ {
    move |s, v, vl| {
        let (a, b) = (idm.max_acceleration as f64, idm.comfortable_deceleration as f64);
        let s_star =
            idm.min_gap_m as f64 + (v * idm.time_headway_s as f64 + v * (v - vl) / (2.0 * (a * b).sqrt())).max(0.0);
        a * (1.0 - (v / v0).powf(idm.exponent as f64) - (s_star / s).powi(2))
    }
}

/// IDM's equilibrium at `density_per_km` (the speed whose equilibrium gap fills the spacing; 0 at or above
/// the jam density).
pub fn idm_equilibrium_at_density(idm: &Idm, v0: f64, vehicle_length_m: f64, density_per_km: f64) -> Equilibrium {
    let gap = 1000.0 / density_per_km - vehicle_length_m;
    let (mut lo, mut hi) = (0.0, v0 * (1.0 - 1e-12));
    if idm_equilibrium_gap(idm, v0, lo) >= gap {
        return idm_equilibrium(idm, v0, vehicle_length_m, 0.0);
    }
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if idm_equilibrium_gap(idm, v0, mid) < gap { lo = mid } else { hi = mid }
    }
    idm_equilibrium(idm, v0, vehicle_length_m, 0.5 * (lo + hi))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn idm_equilibrium_and_its_capacity() {
        let idm = Idm::default();
        // At v = 0 the gap is s0, the density the jam density 1 / (s0 + l).
        let jam = idm_equilibrium(&idm, 36.11, 5.0, 0.0);
        assert!((jam.density_per_km - 1000.0 / 7.0).abs() < 1e-9 && jam.flow_per_h == 0.0);
        let c = idm_capacity(&idm, 36.11, 5.0);
        for v in [5.0, 10.0, 15.0, 25.0, 30.0, 35.0] {
            assert!(idm_equilibrium(&idm, 36.11, 5.0, v).flow_per_h <= c.flow_per_h + 1e-6);
        }
        // T = 1.5 s, s0 = 2 m, l = 5 m: below the 3600 / T = 2400 veh/h of a rigid time headway.
        assert!((1600.0..2400.0).contains(&c.flow_per_h), "{c:?}");
        // The criterion agrees with the amplification at low frequency.
        let f = idm_accel(&idm, 36.11);
        for v in [10.0, 25.0] {
            let p = partials(&f, idm_equilibrium_gap(&idm, 36.11, v), v);
            assert_eq!(string_criterion(p) >= 0.0, amplification(p, 1e-3) <= 1.0, "v = {v}");
        }
    }
}
