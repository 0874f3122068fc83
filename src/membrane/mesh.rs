//! Closed triangle meshes of capsule membranes.
//!
//! A [`Mesh`] is a list of vertices and a list of triangles (vertex indices). A *valid* membrane
//! mesh (see [`Mesh::validate`]) is a closed, connected, orientable 2-manifold of genus 0
//! (Euler characteristic V − E + F = 2) whose triangles are all oriented the same way, with the
//! normal (x_b − x_a) × (x_c − x_a) pointing outward, i.e. a positive enclosed volume
//! V = Σ_f x_a · (x_b × x_c) / 6.
//!
//! The default mesh is the geodesic icosphere of docs/design.md §3 and Guglietta et al. (2023) §2.3:
//! each of the 20 faces of an icosahedron is split into n² triangles and the new vertices are
//! projected radially onto the sphere, which gives 10n² + 2 vertices and 20n² faces
//! (n = 11: 1212 nodes, 2420 faces, the paper's mesh).
//!
//! Readers and writers for OFF, OBJ, STL and PLY live in [`crate::membrane::mesh_io`].

use super::tensor::{add3, cross, dot, norm3, scale3, sub3, Lanes, Real, LANES};
use std::collections::HashMap;
use thiserror::Error;

/// Everything that can be wrong with a membrane mesh or a mesh file.
#[derive(Debug, Error)]
pub enum MeshError {
    /// The file could not be read.
    #[error("cannot read mesh file {path}")]
    Io {
        /// The path.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a well-formed mesh of the given format.
    #[error("{format} parse error at {location}: {message}")]
    Parse {
        /// "OFF", "OBJ", "STL" or "PLY".
        format: &'static str,
        /// Line number (text formats) or byte offset (binary formats), as text.
        location: String,
        /// What is wrong.
        message: String,
    },
    /// The file extension names no supported format.
    #[error("unknown mesh format for {0:?} (expected .off, .obj, .stl or .ply)")]
    UnknownFormat(String),
    /// Too few vertices or faces to enclose a volume.
    #[error("mesh too small: {vertices} vertices, {faces} faces (need at least 4 and 4)")]
    TooSmall {
        /// Vertex count.
        vertices: usize,
        /// Face count.
        faces: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("vertex {0} has a non-finite coordinate")]
    NonFinite(usize),
    /// A face refers to a vertex that does not exist.
    #[error("face {face} refers to vertex {index}, but the mesh has only {vertices} vertices")]
    IndexOutOfRange {
        /// Face index.
        face: usize,
        /// Offending vertex index.
        index: u32,
        /// Vertex count.
        vertices: usize,
    },
    /// A face repeats a vertex or has zero area.
    #[error("face {0} is degenerate (repeated vertex or zero area)")]
    DegenerateFace(usize),
    /// An edge belongs to one face only: the mesh has a hole.
    #[error("mesh is open: edge ({0}, {1}) belongs to only one face")]
    OpenEdge(u32, u32),
    /// An edge is shared by more than two faces.
    #[error("mesh is not a manifold: edge ({a}, {b}) is shared by {count} faces")]
    NonManifoldEdge {
        /// First vertex.
        a: u32,
        /// Second vertex.
        b: u32,
        /// Number of faces on the edge.
        count: usize,
    },
    /// Two neighbouring faces traverse their shared edge in the same direction.
    #[error(
        "faces are inconsistently oriented: edge {0} -> {1} is traversed in the same direction by two faces"
    )]
    InconsistentOrientation(u32, u32),
    /// A vertex belongs to no face.
    #[error("vertex {0} belongs to no face")]
    UnreferencedVertex(usize),
    /// More than one connected piece.
    #[error("mesh has {0} disconnected pieces (a membrane must be one closed surface)")]
    Disconnected(usize),
    /// Not a topological sphere.
    #[error("Euler characteristic V - E + F = {0}, expected 2 (a closed surface of genus 0)")]
    EulerCharacteristic(i64),
    /// Consistently oriented, but inward.
    #[error(
        "mesh is oriented inward (enclosed volume {0} <= 0); flip it with Mesh::flip_orientation"
    )]
    InwardOrientation(f64),
    /// Invalid argument (radius, subdivision).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
}

/// A triangle mesh: vertex positions and triangles (indices into `vertices`), counter-clockwise
/// seen from outside.
#[derive(Clone, Debug, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f64; 3]>,
    /// Triangles as vertex indices; normal (x_b − x_a) × (x_c − x_a) points outward.
    pub faces: Vec<[u32; 3]>,
}

/// Topological counts of a mesh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Topology {
    /// Vertices V.
    pub vertices: usize,
    /// Undirected edges E.
    pub edges: usize,
    /// Faces F.
    pub faces: usize,
}

impl Topology {
    /// Euler characteristic V − E + F.
    pub fn euler_characteristic(&self) -> i64 {
        self.vertices as i64 - self.edges as i64 + self.faces as i64
    }
}

impl Mesh {
    /// Builds a mesh and checks it with [`Mesh::validate`].
    pub fn new(vertices: Vec<[f64; 3]>, faces: Vec<[u32; 3]>) -> Result<Self, MeshError> {
        let m = Mesh { vertices, faces };
        m.validate()?;
        Ok(m)
    }

    /// Geodesic icosphere of frequency `n ≥ 1` (each icosahedron face split into n² triangles,
    /// vertices projected radially onto the sphere of radius `radius` about `centre`):
    /// 10n² + 2 vertices, 30n² edges, 20n² faces, outward-oriented. The vertex and face order is
    /// deterministic.
    pub fn icosphere(n: usize, radius: f64, centre: [f64; 3]) -> Result<Self, MeshError> {
        if n == 0 || n > 1000 {
            return Err(MeshError::InvalidArgument(format!(
                "icosphere frequency must be in 1..=1000, got {n}"
            )));
        }
        if !(radius.is_finite() && radius > 0.0) {
            return Err(MeshError::InvalidArgument(format!(
                "radius must be positive and finite, got {radius}"
            )));
        }
        let (ico_v, ico_f) = icosahedron();
        let nn = n as u32;
        // A lattice point on face (A, B, C) is (i A + j B + k C)/n with i + j + k = n. Its key is
        // the sorted list of (icosahedron vertex, weight) with nonzero weight, shared by the
        // faces that meet on an edge or at a corner.
        let mut index: HashMap<[(u32, u32); 3], u32> = HashMap::new();
        let mut vertices: Vec<[f64; 3]> = Vec::with_capacity(10 * n * n + 2);
        let mut faces: Vec<[u32; 3]> = Vec::with_capacity(20 * n * n);
        let mut vertex_of = |tri: [u32; 3], j: u32, k: u32| -> u32 {
            let i = nn - j - k;
            let mut key = [(u32::MAX, 0u32); 3];
            let mut m = 0;
            for (v, w) in [(tri[0], i), (tri[1], j), (tri[2], k)] {
                if w > 0 {
                    key[m] = (v, w);
                    m += 1;
                }
            }
            key.sort_unstable();
            *index.entry(key).or_insert_with(|| {
                let a = ico_v[tri[0] as usize];
                let b = ico_v[tri[1] as usize];
                let c = ico_v[tri[2] as usize];
                let p = add3(
                    add3(scale3(a, i as f64), scale3(b, j as f64)),
                    scale3(c, k as f64),
                );
                let p = scale3(p, radius / norm3(p));
                vertices.push(add3(p, centre));
                (vertices.len() - 1) as u32
            })
        };
        for tri in ico_f {
            // (j, k): steps along AB and AC.
            for j in 0..nn {
                for k in 0..(nn - j) {
                    let p0 = vertex_of(tri, j, k);
                    let p1 = vertex_of(tri, j + 1, k);
                    let p2 = vertex_of(tri, j, k + 1);
                    faces.push([p0, p1, p2]);
                    if j + k + 1 < nn {
                        let p3 = vertex_of(tri, j + 1, k + 1);
                        faces.push([p1, p3, p2]);
                    }
                }
            }
        }
        Ok(Mesh { vertices, faces })
    }

    /// Number of vertices.
    pub fn num_vertices(&self) -> usize {
        self.vertices.len()
    }
    /// Number of faces.
    pub fn num_faces(&self) -> usize {
        self.faces.len()
    }

    /// Enclosed volume V = Σ_f x_a · (x_b × x_c) / 6 (signed: positive for outward orientation).
    pub fn volume(&self) -> f64 {
        volume_of(&self.vertices, &self.faces)
    }

    /// Total area Σ_f |(x_b − x_a) × (x_c − x_a)| / 2.
    pub fn area(&self) -> f64 {
        self.faces
            .iter()
            .map(|f| {
                let [a, b, c] = corners(&self.vertices, f);
                0.5 * norm3(cross(sub3(b, a), sub3(c, a)))
            })
            .sum()
    }

    /// Centroid of the enclosed volume, from the decomposition into tetrahedra (origin, a, b, c):
    /// x_c = Σ_f V_f (a + b + c)/4 / Σ_f V_f, V_f = a·(b×c)/6. Exact for the polyhedron.
    pub fn volume_centroid(&self) -> [f64; 3] {
        volume_centroid_of(&self.vertices, &self.faces).0
    }

    /// Equivalent radius R_eq = (3V / 4π)^{1/3}, the radius of the sphere of the same volume.
    pub fn equivalent_radius(&self) -> f64 {
        (3.0 * self.volume() / (4.0 * std::f64::consts::PI)).cbrt()
    }

    /// Reverses the orientation of every face (turns an inward-oriented mesh outward).
    pub fn flip_orientation(&mut self) {
        for f in &mut self.faces {
            f.swap(1, 2);
        }
    }

    /// Moves the volume centroid to `centre` and scales about it so that the equivalent radius
    /// (3V/4π)^{1/3} equals `radius`. Validates the mesh first.
    pub fn normalised(mut self, radius: f64, centre: [f64; 3]) -> Result<Self, MeshError> {
        if !(radius.is_finite() && radius > 0.0) {
            return Err(MeshError::InvalidArgument(format!(
                "radius must be positive and finite, got {radius}"
            )));
        }
        self.validate()?;
        let c = self.volume_centroid();
        let s = radius / self.equivalent_radius();
        for v in &mut self.vertices {
            *v = add3(scale3(sub3(*v, c), s), centre);
        }
        Ok(self)
    }

    /// Topological counts (V, E, F), without validation.
    pub fn topology(&self) -> Topology {
        let mut edges: Vec<(u32, u32)> = self
            .faces
            .iter()
            .flat_map(|f| (0..3).map(move |e| (f[e].min(f[(e + 1) % 3]), f[e].max(f[(e + 1) % 3]))))
            .collect();
        edges.sort_unstable();
        edges.dedup();
        Topology {
            vertices: self.vertices.len(),
            edges: edges.len(),
            faces: self.faces.len(),
        }
    }

    /// Checks that the mesh is a valid membrane: at least 4 vertices and faces, finite
    /// coordinates, indices in range, no degenerate face, every edge shared by exactly two faces
    /// (closed 2-manifold), every directed edge used once (consistent orientation), no unused
    /// vertex, one connected piece, Euler characteristic 2, positive volume (outward).
    /// The first problem found is returned as a [`MeshError`] naming the faces, edges or
    /// vertices involved.
    pub fn validate(&self) -> Result<(), MeshError> {
        let nv = self.vertices.len();
        let nf = self.faces.len();
        if nv < 4 || nf < 4 {
            return Err(MeshError::TooSmall {
                vertices: nv,
                faces: nf,
            });
        }
        for (i, v) in self.vertices.iter().enumerate() {
            if !v.iter().all(|x| x.is_finite()) {
                return Err(MeshError::NonFinite(i));
            }
        }
        for (fi, f) in self.faces.iter().enumerate() {
            for &ix in f {
                if ix as usize >= nv {
                    return Err(MeshError::IndexOutOfRange {
                        face: fi,
                        index: ix,
                        vertices: nv,
                    });
                }
            }
            if f[0] == f[1] || f[1] == f[2] || f[0] == f[2] {
                return Err(MeshError::DegenerateFace(fi));
            }
            let [a, b, c] = corners(&self.vertices, f);
            let n = norm3(cross(sub3(b, a), sub3(c, a)));
            let scale = dot(sub3(b, a), sub3(b, a)).max(dot(sub3(c, a), sub3(c, a)));
            if n.is_nan() || n <= 1e-14 * scale {
                return Err(MeshError::DegenerateFace(fi));
            }
        }
        // Directed edges, sorted: detect duplicates (inconsistent orientation or non-manifold)
        // and missing twins (open).
        let mut directed: Vec<(u32, u32)> = self
            .faces
            .iter()
            .flat_map(|f| (0..3).map(move |e| (f[e], f[(e + 1) % 3])))
            .collect();
        directed.sort_unstable();
        let mut undirected: Vec<(u32, u32)> = directed
            .iter()
            .map(|&(a, b)| (a.min(b), a.max(b)))
            .collect();
        undirected.sort_unstable();
        let mut i = 0;
        let mut n_edges = 0usize;
        while i < undirected.len() {
            let mut j = i;
            while j < undirected.len() && undirected[j] == undirected[i] {
                j += 1;
            }
            let (a, b) = undirected[i];
            match j - i {
                1 => return Err(MeshError::OpenEdge(a, b)),
                2 => {}
                count => return Err(MeshError::NonManifoldEdge { a, b, count }),
            }
            n_edges += 1;
            i = j;
        }
        for w in directed.windows(2) {
            if w[0] == w[1] {
                return Err(MeshError::InconsistentOrientation(w[0].0, w[0].1));
            }
        }
        // Unused vertices and connectivity (union-find over faces' vertices).
        let mut used = vec![false; nv];
        let mut parent: Vec<usize> = (0..nv).collect();
        fn find(p: &mut [usize], mut x: usize) -> usize {
            while p[x] != x {
                p[x] = p[p[x]];
                x = p[x];
            }
            x
        }
        for f in &self.faces {
            for &v in f {
                used[v as usize] = true;
            }
            let r0 = find(&mut parent, f[0] as usize);
            for &v in &f[1..] {
                let r = find(&mut parent, v as usize);
                if r != r0 {
                    parent[r] = r0;
                }
            }
        }
        if let Some(v) = used.iter().position(|u| !u) {
            return Err(MeshError::UnreferencedVertex(v));
        }
        let pieces = (0..nv).filter(|&v| find(&mut parent, v) == v).count();
        if pieces != 1 {
            return Err(MeshError::Disconnected(pieces));
        }
        let chi = nv as i64 - n_edges as i64 + nf as i64;
        if chi != 2 {
            return Err(MeshError::EulerCharacteristic(chi));
        }
        let v = self.volume();
        if v.is_nan() || v <= 0.0 {
            return Err(MeshError::InwardOrientation(v));
        }
        Ok(())
    }
}

/// The three corner positions of a face.
#[inline]
pub fn corners(x: &[[f64; 3]], f: &[u32; 3]) -> [[f64; 3]; 3] {
    [x[f[0] as usize], x[f[1] as usize], x[f[2] as usize]]
}

/// The faces of lane block `b` (`LANES` consecutive faces; the padding lanes of a last, partial
/// block repeat its last face) and how many of them are real.
#[inline(always)]
pub fn block_faces(faces: &[[u32; 3]], b: usize) -> ([[u32; 3]; LANES], usize) {
    let (n, base) = (faces.len(), b * LANES);
    (
        std::array::from_fn(|l| faces[(base + l).min(n - 1)]),
        LANES.min(n - base),
    )
}

/// The corner positions of the faces `fs`, one face per lane, written lane by lane: a
/// temporary array of all corners costs a store-forwarding stall per face
/// (docs/performance.md, the face kernel in f32).
#[inline(always)]
pub fn corner_lanes(x: &[[f64; 3]], fs: &[[u32; 3]; LANES]) -> [[Lanes; 3]; 3] {
    let mut xl = [[Lanes::splat(0.0); 3]; 3];
    for (l, f) in fs.iter().enumerate() {
        let c = corners(x, f);
        for k in 0..3 {
            for d in 0..3 {
                xl[k][d].0[l] = c[k][d];
            }
        }
    }
    xl
}

/// Signed enclosed volume V = Σ_f x_a · (x_b × x_c) / 6 of a closed mesh with positions `x`.
pub fn volume_of(x: &[[f64; 3]], faces: &[[u32; 3]]) -> f64 {
    faces
        .iter()
        .map(|f| {
            let [a, b, c] = corners(x, f);
            dot(a, cross(b, c))
        })
        .sum::<f64>()
        / 6.0
}

/// Volume centroid and volume (see [`Mesh::volume_centroid`]), computed about the first vertex
/// to limit round-off for meshes far from the origin.
pub fn volume_centroid_of(x: &[[f64; 3]], faces: &[[u32; 3]]) -> ([f64; 3], f64) {
    let o = x.first().copied().unwrap_or([0.0; 3]);
    let mut v = 0.0;
    let mut m = [0.0; 3];
    for f in faces {
        let [a, b, c] = corners(x, f);
        let (a, b, c) = (sub3(a, o), sub3(b, o), sub3(c, o));
        let vf = dot(a, cross(b, c)) / 6.0;
        v += vf;
        m = add3(m, scale3(add3(add3(a, b), c), vf / 4.0));
    }
    (add3(scale3(m, 1.0 / v), o), v)
}

/// The regular icosahedron with vertices (0, ±1, ±φ) and cyclic permutations (edge length 2),
/// faces found as the 20 triples of mutually adjacent vertices, oriented outward.
fn icosahedron() -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let p = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v = Vec::with_capacity(12);
    for s1 in [-1.0, 1.0] {
        for s2 in [-1.0, 1.0] {
            v.push([0.0, s1, s2 * p]);
            v.push([s1, s2 * p, 0.0]);
            v.push([s2 * p, 0.0, s1]);
        }
    }
    let adjacent = |i: usize, j: usize| {
        let d = sub3(v[i], v[j]);
        (dot(d, d) - 4.0).abs() < 1e-9
    };
    let mut f = Vec::with_capacity(20);
    for i in 0..12 {
        for j in (i + 1)..12 {
            for k in (j + 1)..12 {
                if adjacent(i, j) && adjacent(j, k) && adjacent(i, k) {
                    let n = cross(sub3(v[j], v[i]), sub3(v[k], v[i]));
                    if dot(n, v[i]) > 0.0 {
                        f.push([i as u32, j as u32, k as u32]);
                    } else {
                        f.push([i as u32, k as u32, j as u32]);
                    }
                }
            }
        }
    }
    debug_assert_eq!(f.len(), 20);
    (v, f)
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    #[test]
    fn membrane_icosphere_counts_and_euler() {
        for n in [1usize, 2, 3, 5, 11] {
            let m = Mesh::icosphere(n, 1.0, [0.0; 3]).unwrap();
            let t = m.topology();
            assert_eq!(t.vertices, 10 * n * n + 2, "n = {n}");
            assert_eq!(t.faces, 20 * n * n, "n = {n}");
            assert_eq!(t.edges, 30 * n * n, "n = {n}");
            assert_eq!(t.euler_characteristic(), 2);
            m.validate().unwrap();
        }
        let m = Mesh::icosphere(11, 8.0, [1.0, 2.0, 3.0]).unwrap();
        assert_eq!(m.num_vertices(), 1212);
        assert_eq!(m.num_faces(), 2420);
    }

    #[test]
    fn membrane_icosphere_radius_orientation_area_volume() {
        let r = 8.0;
        let c = [10.0, -3.0, 5.5];
        let m = Mesh::icosphere(11, r, c).unwrap();
        for v in &m.vertices {
            assert!((norm3(sub3(*v, c)) - r).abs() < 1e-12 * r);
        }
        // every face normal points away from the centre
        for f in &m.faces {
            let [a, b, cc] = corners(&m.vertices, f);
            let n = cross(sub3(b, a), sub3(cc, a));
            let g = scale3(add3(add3(a, b), cc), 1.0 / 3.0);
            assert!(dot(n, sub3(g, c)) > 0.0);
        }
        // The inscribed polyhedron falls short of the sphere by O(h²): measured deficits for
        // n = 11 are 0.254 % (area) and 0.457 % (volume); require a deficit below 0.3 % and
        // 0.5 %.
        let a_s = 4.0 * std::f64::consts::PI * r * r;
        let v_s = a_s * r / 3.0;
        let (da, dv) = (1.0 - m.area() / a_s, 1.0 - m.volume() / v_s);
        assert!(da > 0.0 && da < 3e-3, "area deficit {da}");
        assert!(dv > 0.0 && dv < 5e-3, "volume deficit {dv}");
        let g = m.volume_centroid();
        assert!(norm3(sub3(g, c)) < 1e-10);
    }

    #[test]
    fn membrane_rejects_open_misoriented_and_bad_meshes() {
        let m = Mesh::icosphere(2, 1.0, [0.0; 3]).unwrap();
        // open: drop a face
        let mut open = m.clone();
        open.faces.pop();
        assert!(matches!(open.validate(), Err(MeshError::OpenEdge(..))));
        // one face flipped
        let mut flipped = m.clone();
        flipped.faces[7].swap(1, 2);
        assert!(matches!(
            flipped.validate(),
            Err(MeshError::InconsistentOrientation(..))
        ));
        // all faces flipped: consistent but inward
        let mut inward = m.clone();
        inward.flip_orientation();
        assert!(matches!(
            inward.validate(),
            Err(MeshError::InwardOrientation(_))
        ));
        inward.flip_orientation();
        inward.validate().unwrap();
        // out-of-range index
        let mut bad = m.clone();
        bad.faces[0][2] = 10_000;
        assert!(matches!(
            bad.validate(),
            Err(MeshError::IndexOutOfRange { .. })
        ));
        // degenerate
        let mut deg = m.clone();
        deg.faces[0][1] = deg.faces[0][0];
        assert!(matches!(deg.validate(), Err(MeshError::DegenerateFace(0))));
        // two spheres: disconnected
        let other = Mesh::icosphere(2, 1.0, [5.0, 0.0, 0.0]).unwrap();
        let off = m.vertices.len() as u32;
        let mut two = m.clone();
        two.vertices.extend(other.vertices.iter());
        two.faces.extend(
            other
                .faces
                .iter()
                .map(|f| [f[0] + off, f[1] + off, f[2] + off]),
        );
        assert!(matches!(two.validate(), Err(MeshError::Disconnected(2))));
        // unused vertex
        let mut extra = m.clone();
        extra.vertices.push([9.0, 9.0, 9.0]);
        assert!(matches!(
            extra.validate(),
            Err(MeshError::UnreferencedVertex(_))
        ));
        // NaN
        let mut nan = m.clone();
        nan.vertices[3][1] = f64::NAN;
        assert!(matches!(nan.validate(), Err(MeshError::NonFinite(3))));
        // a torus has χ = 0
        assert!(matches!(
            torus(6, 4).validate(),
            Err(MeshError::EulerCharacteristic(0))
        ));
        assert!(Mesh::icosphere(0, 1.0, [0.0; 3]).is_err());
        assert!(Mesh::icosphere(3, -1.0, [0.0; 3]).is_err());
    }

    fn torus(nu: usize, nv: usize) -> Mesh {
        let mut vertices = Vec::new();
        for i in 0..nu {
            for j in 0..nv {
                let u = i as f64 / nu as f64 * std::f64::consts::TAU;
                let v = j as f64 / nv as f64 * std::f64::consts::TAU;
                vertices.push([
                    (3.0 + v.cos()) * u.cos(),
                    (3.0 + v.cos()) * u.sin(),
                    v.sin(),
                ]);
            }
        }
        let id = |i: usize, j: usize| ((i % nu) * nv + (j % nv)) as u32;
        let mut faces = Vec::new();
        for i in 0..nu {
            for j in 0..nv {
                faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        Mesh { vertices, faces }
    }

    #[test]
    fn membrane_normalised_scales_to_equivalent_radius() {
        let m = Mesh::icosphere(4, 3.0, [1.0, 1.0, 1.0]).unwrap();
        let n = m.normalised(5.0, [0.0, 2.0, 0.0]).unwrap();
        assert!((n.equivalent_radius() - 5.0).abs() < 1e-12);
        assert!(norm3(sub3(n.volume_centroid(), [0.0, 2.0, 0.0])) < 1e-12);
    }
}
