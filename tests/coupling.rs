//! The immersed-boundary coupling and the single capsule (issue: IB coupling and the
//! single-capsule shear experiment).

use capsflow::config::{KernelKind, Precision};
use capsflow::fluid::ZBoundary;
use capsflow::membrane::{Capsules, MembraneParams, Mesh};
use capsflow::sim::coupled::Coupled;
use capsflow::sim::new_fluid;
mod common;
use common::capsule;

/// Through a whole coupled step, the fluid gains exactly the sum of the nodal forces, also for a
/// capsule straddling the periodic boundary (no ghost copies that would spread it twice).
#[test]
fn coupled_step_transfers_exactly_the_nodal_forces_across_the_periodic_boundary() {
    for kernel in [
        KernelKind::TwoPoint,
        KernelKind::Peskin3,
        KernelKind::Peskin4,
    ] {
        let size = [20, 18, 16];
        let mut fluid = new_fluid(Precision::F64, size, 1.0, ZBoundary::Periodic);
        fluid.init_rest();
        // Centre near the x = 0 and y = 0 corner: the membrane wraps in x and y.
        let caps = capsule(1e-3, 4.0, 6, [0.3, -0.4, 7.5], 1.2);
        let mut sys = Coupled::new(fluid, caps, kernel, true);
        // Membrane forces are self-equilibrated (they sum to zero), so a double-counting
        // coupling would still conserve momentum: add a net force on every node.
        sys.node_force = vec![[2e-5, -1e-5, 3e-5]];
        let p0 = sys.fluid.momentum();
        sys.step().unwrap();
        let p1 = sys.fluid.momentum();
        let total: [f64; 3] = (0..3)
            .map(|a| sys.forces.iter().map(|f| f[a]).sum::<f64>())
            .collect::<Vec<_>>()
            .try_into()
            .unwrap();
        let scale: f64 = sys
            .forces
            .iter()
            .map(|f| f[0].abs() + f[1].abs() + f[2].abs())
            .sum();
        assert!(
            total.iter().all(|t| t.abs() > 1e-3),
            "net force too small to test: {total:?}"
        );
        let spread = sys.fluid.force_field().total();
        for a in 0..3 {
            assert!(
                (spread[a] - total[a]).abs() < 1e-14 * scale,
                "{kernel:?}: spread {} vs nodal {}",
                spread[a],
                total[a]
            );
            assert!(
                (p1[a] - p0[a] - total[a]).abs() < 1e-13 * scale,
                "{kernel:?}: momentum {} vs {}",
                p1[a] - p0[a],
                total[a]
            );
        }
    }
}

/// Node displacement fit: centroid velocity and rotation rate about y in the xz-plane.
fn rotation_rate(x: &[[f64; 3]], u: &[[f64; 3]]) -> (f64, [f64; 3]) {
    let n = x.len() as f64;
    let c: Vec<f64> = (0..3)
        .map(|a| x.iter().map(|p| p[a]).sum::<f64>() / n)
        .collect();
    let uc: Vec<f64> = (0..3)
        .map(|a| u.iter().map(|p| p[a]).sum::<f64>() / n)
        .collect();
    let (mut num, mut den) = (0.0, 0.0);
    for (p, v) in x.iter().zip(u) {
        let (dx, dz) = (p[0] - c[0], p[2] - c[2]);
        let (ux, uz) = (v[0] - uc[0], v[2] - uc[2]);
        num += dz * ux - dx * uz;
        den += dx * dx + dz * dz;
    }
    (num / den, [c[0], c[1], c[2]])
}

/// A nearly rigid capsule at the channel centre stays there and spins at γ̇/2 (the rotation of
/// simple shear). Tolerance 3 %: the walls are 6.4 R apart and the kernel smears the surface
/// by about one lattice spacing, each worth about a percent here.
#[test]
fn stiff_capsule_in_couette_flow_stays_centred_and_rotates_at_half_the_shear_rate() {
    let size = [32, 32, 32];
    let shear = 4e-4;
    let uw = shear * 32.0 / 2.0;
    let mut fluid = new_fluid(
        Precision::F64,
        size,
        1.0,
        ZBoundary::Walls {
            bottom: [-uw, 0.0, 0.0],
            top: [uw, 0.0, 0.0],
        },
    );
    fluid.init_couette(shear);
    let mu = 1.0 / 6.0;
    let radius = 5.0;
    // Ca = 0.002: k_S = μγ̇R/Ca.
    let k_s = mu * shear * radius / 0.002;
    let centre = [15.5, 15.5, 15.5];
    let caps = capsule(k_s, radius, 6, centre, 1.0);
    let mut sys = Coupled::new(fluid, caps, KernelKind::TwoPoint, false);
    for _ in 0..1500 {
        sys.step().unwrap();
    }
    let (omega, c) = rotation_rate(sys.capsules.positions(), &sys.velocities);
    let rel = omega / (shear / 2.0) - 1.0;
    eprintln!("rotation rate / (γ̇/2) - 1 = {rel:.4}");
    assert!(
        rel.abs() < 0.03,
        "rotation rate {omega:e} vs γ̇/2 = {:e} ({:.2} %)",
        shear / 2.0,
        100.0 * rel
    );
    for a in 0..3 {
        assert!(
            (c[a] - centre[a]).abs() < 0.01 * radius,
            "centroid drifted to {c:?}"
        );
    }
    let shape = &sys.capsules.shapes()[0];
    assert!(
        shape.deformation < 0.02,
        "a stiff capsule deformed: D = {}",
        shape.deformation
    );
}

/// In a uniform flow (periodic box) the capsule is carried with the fluid, undeformed.
#[test]
fn capsule_moves_with_a_uniform_flow() {
    let size = [24, 20, 20];
    let u = [2e-3, -1e-3, 5e-4];
    let mut fluid = new_fluid(Precision::F64, size, 0.8, ZBoundary::Periodic);
    fluid.init_uniform(u);
    let centre = [11.2, 9.7, 9.9];
    let caps = capsule(1e-3, 4.0, 5, centre, 1.0);
    let mut sys = Coupled::new(fluid, caps, KernelKind::Peskin4, true);
    let steps = 2000;
    for _ in 0..steps {
        sys.step().unwrap();
    }
    let c = sys.capsules.shapes()[0].centroid;
    for a in 0..3 {
        let expect = centre[a] + u[a] * steps as f64;
        assert!(
            (c[a] - expect).abs() < 1e-6 * steps as f64,
            "axis {a}: {} vs {expect}",
            c[a]
        );
    }
}

/// Two capsules pushed against each other by opposite body forces in a fluid at rest never
/// interpenetrate. With the paper's δ0 = 1 the IB fluid film alone keeps them > 1 apart here
/// (measured: closest nodes 1.16 while the centroids come within 5.7 of each other); with
/// δ0 = 2 the contact law acts (pairs > 0) and holds them apart too.
#[test]
fn capsules_driven_against_each_other_never_interpenetrate() {
    for range in [1.0, 2.0] {
        let size = [48, 24, 24];
        let mut fluid = new_fluid(Precision::F64, size, 1.0, ZBoundary::Periodic);
        fluid.init_rest();
        let radius = 5.0;
        let k_s = 5e-3;
        let mut params = MembraneParams::skalak(k_s, k_s);
        params.k_v = 10.0 * k_s / radius;
        let mut caps = Capsules::new(params).unwrap();
        let t = caps
            .add_template(Mesh::icosphere(5, radius, [0.0; 3]).unwrap())
            .unwrap();
        caps.add_capsule(t, [17.0, 11.5, 11.5]).unwrap();
        caps.add_capsule(t, [28.5, 11.5, 11.5]).unwrap();
        let mut sys = Coupled::new(fluid, caps, KernelKind::TwoPoint, true);
        sys.contact.range = range;
        // Per node 6e-4 towards the other capsule: strong enough to squeeze out the film.
        sys.node_force = vec![[6e-4, 0.0, 0.0], [-6e-4, 0.0, 0.0]];
        let mut min_gap = f64::INFINITY;
        let mut touched = false;
        for _ in 0..6000 {
            sys.step().unwrap();
            min_gap = min_gap.min(sys.contact_stats.min_gap);
            touched |= sys.contact_stats.pairs > 0;
        }
        let sh = sys.capsules.shapes();
        let sep = sh[1].centroid[0] - sh[0].centroid[0];
        eprintln!("δ0 = {range}: closest nodes {min_gap:.3}, centroid separation {sep:.2}, contact seen: {touched}");
        assert!(
            min_gap > 0.25,
            "δ0 = {range}: membranes came within {min_gap} of each other"
        );
        assert!(sep > 0.0);
        if range > 1.5 {
            assert!(
                touched,
                "the contact law never acted: the test does not test it"
            );
        }
    }
}
