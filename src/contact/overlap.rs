//! Overlap between capsules, for the output-time checks of a run ([`crate::sim::stability`]).
//!
//! For every pair of capsules whose bounding spheres (around the node mean,
//! minimum image in the periodic directions) come within two edge lengths, a node of one
//! capsule is inside the other when the winding number of the other's closed surface around it
//! (the solid angle it subtends / 4π, exact for any closed triangulated surface, convex or not)
//! exceeds ½. Only the nodes that can be inside are tested ([`find_overlap`]: those within
//! ℓ_A + ℓ_B of the other capsule's nodes), and the nearest-node distances that select them also
//! give the gap. Measured for two 2420-face ellipsoids (D ≈ 0.3) side by side 0.3 Δx apart, the
//! worst case for the bounding-sphere filter: 5 ms per touching pair on 2 cores (25 ms testing
//! every node in the bounding sphere), only at output times,
//! nothing for capsules apart. An overlap shallower than a mesh spacing, with no node inside the
//! other surface, shows up as a small gap instead.

use rayon::prelude::*;

/// A capsule's surface for [`find_overlap`]: unwrapped node positions and faces indexing them,
/// oriented outwards.
#[derive(Clone, Copy)]
pub struct Body<'a> {
    pub positions: &'a [[f64; 3]],
    pub faces: &'a [[u32; 3]],
}

/// What [`find_overlap`] found.
#[derive(Clone, Debug, PartialEq)]
pub enum Overlap {
    /// Node `node` of `capsule` lies inside `other` (winding number `winding`).
    Inside {
        capsule: usize,
        node: usize,
        other: usize,
        winding: f64,
    },
    /// The closest nodes of two capsules are `distance` apart, below the gap limit.
    Gap {
        capsule: usize,
        node: usize,
        other: usize,
        other_node: usize,
        distance: f64,
    },
}

/// The mean of node positions (unwrapped): the centre of a capsule's bounding sphere.
pub fn mean(p: &[[f64; 3]]) -> [f64; 3] {
    let n = p.len().max(1) as f64;
    let s = p
        .iter()
        .fold([0.0; 3], |a, x| [a[0] + x[0], a[1] + x[1], a[2] + x[2]]);
    [s[0] / n, s[1] / n, s[2] / n]
}

/// Minimum-image difference a − b (`periodic[k]` = the box length if direction k is periodic).
fn diff(a: &[f64; 3], b: &[f64; 3], periodic: &[Option<f64>; 3]) -> [f64; 3] {
    let mut d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    for k in 0..3 {
        if let Some(l) = periodic[k] {
            d[k] -= l * (d[k] / l).round();
        }
    }
    d
}

fn norm(d: &[f64; 3]) -> f64 {
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// The winding number of a closed triangulated surface around p: Σ solid angles / 4π
/// (van Oosterom & Strackee 1983); ±1 inside, 0 outside.
pub fn winding_number(positions: &[[f64; 3]], faces: &[[u32; 3]], p: [f64; 3]) -> f64 {
    let mut omega = 0.0;
    for f in faces {
        let [a, b, c] = f.map(|i| {
            let v = positions[i as usize];
            [v[0] - p[0], v[1] - p[1], v[2] - p[2]]
        });
        let (la, lb, lc) = (norm(&a), norm(&b), norm(&c));
        let dot = |u: &[f64; 3], v: &[f64; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
        let cross = [
            b[1] * c[2] - b[2] * c[1],
            b[2] * c[0] - b[0] * c[2],
            b[0] * c[1] - b[1] * c[0],
        ];
        let num = dot(&a, &cross);
        let den = la * lb * lc + dot(&a, &b) * lc + dot(&a, &c) * lb + dot(&b, &c) * la;
        omega += 2.0 * num.atan2(den);
    }
    omega / (4.0 * std::f64::consts::PI)
}

/// The longest edge of a closed surface.
fn longest_edge(b: &Body) -> f64 {
    b.faces
        .iter()
        .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
        .map(|(i, j)| {
            let (p, q) = (b.positions[i as usize], b.positions[j as usize]);
            norm(&[p[0] - q[0], p[1] - q[1], p[2] - q[2]])
        })
        .fold(0.0, f64::max)
}

/// The first overlap (capsule pairs in order) among closed surfaces: a node inside another
/// capsule, else the closest pair of nodes of different capsules if nearer than `min_gap`.
/// Positions are unwrapped; `periodic[k]` is the box length of a periodic direction.
///
/// Only nodes that can be inside get the (costly) winding-number test: if a node of A lies
/// inside B, A's surface crosses B's (or A lies wholly inside B), and the inner end of a
/// crossing edge is within ℓ_A + ℓ_B (the longest edges) of a node of B. So the test runs on
/// the nodes of A that are that close to a node of B, plus A's node nearest B's centre (for A
/// wholly inside B); the distances come from a brute-force pass over the nodes of each in the
/// other's bounding sphere (widened by ℓ_A + ℓ_B), which also gives the gap.
pub fn find_overlap(bodies: &[Body], periodic: [Option<f64>; 3], min_gap: f64) -> Option<Overlap> {
    let centre: Vec<[f64; 3]> = bodies.iter().map(|b| mean(b.positions)).collect();
    let radius: Vec<f64> = bodies
        .iter()
        .zip(&centre)
        .map(|(b, c)| {
            b.positions
                .iter()
                .map(|p| norm(&[p[0] - c[0], p[1] - c[1], p[2] - c[2]]))
                .fold(0.0, f64::max)
        })
        .collect();
    let edge: Vec<f64> = bodies.iter().map(longest_edge).collect();
    for a in 0..bodies.len() {
        for b in a + 1..bodies.len() {
            let reach = edge[a] + edge[b];
            let margin = reach.max(min_gap);
            let d = norm(&diff(&centre[a], &centre[b], &periodic));
            if d.is_nan() || d >= radius[a] + radius[b] + margin {
                continue;
            }
            // Nodes of `x` in the widened bounding sphere of `y`, as positions near `y`'s
            // image, with their distance from its centre.
            let near = |x: usize, y: usize| -> Vec<(usize, [f64; 3], f64)> {
                bodies[x]
                    .positions
                    .iter()
                    .enumerate()
                    .filter_map(|(i, p)| {
                        let r = diff(p, &centre[y], &periodic);
                        let dr = norm(&r);
                        (dr < radius[y] + margin).then(|| {
                            let c = centre[y];
                            (i, [c[0] + r[0], c[1] + r[1], c[2] + r[2]], dr)
                        })
                    })
                    .collect()
            };
            let (na, nb) = (near(a, b), near(b, a));
            // Each candidate's nearest candidate of the other capsule, (distance, index): the
            // images of `from` lie near the other's centre, where its unwrapped nodes are.
            let nearest =
                |from: &[(usize, [f64; 3], f64)], to: usize, of: &[(usize, [f64; 3], f64)]| {
                    from.par_iter()
                        .map(|(_, p, _)| {
                            let best = of
                                .iter()
                                .map(|&(j, _, _)| {
                                    let q = bodies[to].positions[j];
                                    let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                                    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2], j)
                                })
                                .fold((f64::INFINITY, 0), |m, v| if v.0 < m.0 { v } else { m });
                            (best.0.sqrt(), best.1)
                        })
                        .collect::<Vec<(f64, usize)>>()
                };
            let (da, db) = (nearest(&na, b, &nb), nearest(&nb, a, &na));
            for (x, y, cand, dist) in [(a, b, &na, &da), (b, a, &nb, &db)] {
                let innermost = cand
                    .iter()
                    .enumerate()
                    .min_by(|p, q| p.1 .2.total_cmp(&q.1 .2))
                    .map(|(k, _)| k);
                let hit = cand
                    .par_iter()
                    .enumerate()
                    .filter(|(k, (_, _, dr))| {
                        *dr < radius[y] && (dist[*k].0 < reach || Some(*k) == innermost)
                    })
                    .find_map_first(|(_, &(i, p, _))| {
                        let w = winding_number(bodies[y].positions, bodies[y].faces, p);
                        (w.abs() > 0.5).then_some((i, w))
                    });
                if let Some((node, winding)) = hit {
                    return Some(Overlap::Inside {
                        capsule: x,
                        node,
                        other: y,
                        winding,
                    });
                }
            }
            if min_gap > 0.0 {
                let best = na
                    .iter()
                    .zip(&da)
                    .map(|(&(i, _, _), &(dist, j))| (dist, i, j))
                    .fold((f64::INFINITY, 0, 0), |m, v| if v.0 < m.0 { v } else { m });
                if best.0 < min_gap {
                    return Some(Overlap::Gap {
                        capsule: a,
                        node: best.1,
                        other: b,
                        other_node: best.2,
                        distance: best.0,
                    });
                }
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::membrane::Mesh;

    #[test]
    fn winding_number_is_one_inside_and_zero_outside() {
        let m = Mesh::icosphere(4, 3.0, [1.0, 2.0, 3.0]).unwrap();
        let w = |p| winding_number(&m.vertices, &m.faces, p);
        assert!((w([1.0, 2.0, 3.0]) - 1.0).abs() < 1e-9);
        assert!((w([3.5, 2.0, 3.0]) - 1.0).abs() < 1e-9);
        assert!(w([4.5, 2.0, 3.0]).abs() < 1e-9);
        assert!(w([1.0, 20.0, 3.0]).abs() < 1e-9);
    }

    /// A capsule wholly inside another, far from its nodes: caught through the node nearest
    /// the other's centre.
    #[test]
    fn a_capsule_engulfed_by_another_overlaps() {
        let small = Mesh::icosphere(3, 1.0, [10.2, 10.1, 9.9]).unwrap();
        let big = Mesh::icosphere(5, 6.0, [10.0, 10.0, 10.0]).unwrap();
        let bodies = [
            Body {
                positions: &small.vertices,
                faces: &small.faces,
            },
            Body {
                positions: &big.vertices,
                faces: &big.faces,
            },
        ];
        let found = find_overlap(&bodies, [Some(40.0), Some(40.0), None], 0.05);
        assert!(
            matches!(
                found,
                Some(Overlap::Inside {
                    capsule: 0,
                    other: 1,
                    ..
                })
            ),
            "{found:?}"
        );
        let apart = Mesh::icosphere(3, 1.0, [30.2, 10.1, 9.9]).unwrap();
        let bodies = [
            Body {
                positions: &apart.vertices,
                faces: &apart.faces,
            },
            bodies[1],
        ];
        assert_eq!(
            find_overlap(&bodies, [Some(40.0), Some(40.0), None], 0.05),
            None
        );
    }
}
