//! A scanned mesh (STL, PLY with faces, OBJ) turned into a scan: its vertices are the
//! measured points, a triangle's interior is the scanner software's interpolation between
//! them. So the scan is the vertices, each weighted by its share of the surrounding area (a
//! third of the area of each triangle it is a corner of), so that a region meshed densely
//! (where the surface curves, or where sweeps overlap) counts by its area and not by its
//! number of vertices. The weights are normalised to a mean of 1 over the scan's points, so
//! that the fit's robust thresholds and noise estimate keep their meaning.
//!
//! **Coarse triangles.** A triangle whose longest edge exceeds [`coarse_edge`] (1/50 of the
//! mesh's bounding-box diagonal: at least 50 samples along the part, which stands for the
//! effects' scale) is too coarse for the effects: a CAD-like export or a decimated flat
//! region, whose few vertices sit on the part's edges. Its interior is sampled: split by
//! bisecting the longest edge until each piece has no edge over the threshold `ℓ` or an area
//! of at most `ℓ²/8` (a fat triangle of size `L` gives about `(L/ℓ)²` pieces, a sliver pieces
//! by its area), one sample at each piece's centroid carrying the piece's area; the triangle
//! gives its corners no share (the
//! midpoint rule on the pieces: exact for linear functions, so the samples carry each
//! corner's third of the area through their coefficients). Samples carry no information of their own: each
//! records the three vertices it interpolates and its barycentric coefficients
//! ([`Source`]), so that the fit's standard errors count vertices, not samples. More than
//! [`MAX_INTERIOR_SAMPLES`] in all and the threshold grows until they fit.
//!
//! **Left out.** A vertex in no triangle (a file's vertex no face uses, or one only in
//! degenerate faces) has no area: it is left out and counted ([`MeshSampling`]).
//!
//! Everything is deterministic (no random numbers): the same mesh gives the same points and
//! weights, bit for bit, with any thread count. Vertex points come first, in the mesh's
//! vertex order, then the interior samples triangle by triangle.

pub use super::weights::MeshSampling;
use super::weights::{PointWeights, Source};
use crate::geometry::mesh::TriMesh;
use crate::geometry::Point3;

/// A triangle is coarse when its longest edge exceeds this fraction of the mesh's
/// bounding-box diagonal.
pub const COARSE_EDGE_FRACTION: f64 = 1.0 / 50.0;
/// Most interior samples a scanned mesh gives.
pub const MAX_INTERIOR_SAMPLES: usize = 2_000_000;
/// The rule in one line, for the fit file and `warpfit info`.
pub const METHOD: &str = "the vertices are the measurements, each weighted by a third of the area of each triangle it is a corner of (mean weight 1); a triangle with an edge longer than 1/50 of the mesh's bounding-box diagonal is sampled inside instead (the centroids of its pieces, split by bisecting the longest edge until none is longer or a piece's area is at most 1/8 of that length squared, each with its piece's area), those samples interpolate its corners and add no measurements";

/// The mean length of the mesh's edges (each triangle's three, shared edges twice).
pub fn mean_edge_length(mesh: &TriMesh) -> f64 {
    let n = mesh.triangles().len();
    let sum: f64 = (0..n).map(|t| edges(mesh, t).iter().sum::<f64>()).sum();
    sum / (3 * n) as f64
}

fn edges(mesh: &TriMesh, t: usize) -> [f64; 3] {
    let [a, b, c] = mesh.triangle(t);
    [(b - a).norm(), (c - b).norm(), (a - c).norm()]
}

fn longest_edge(mesh: &TriMesh, t: usize) -> f64 {
    edges(mesh, t).into_iter().fold(0.0, f64::max)
}

/// The default threshold of a coarse triangle: [`COARSE_EDGE_FRACTION`] of the mesh's
/// bounding-box diagonal.
pub fn coarse_edge(mesh: &TriMesh) -> f64 {
    COARSE_EDGE_FRACTION * mesh.bounding_box().diagonal()
}

/// A piece of a coarse triangle: its corners in barycentric coordinates of the triangle.
type Piece = [[f64; 3]; 3];

/// The pieces of triangle `corners` split by bisecting the longest edge (the first of
/// ab, bc, ca among equals) until each piece has no edge longer than `threshold` or an area
/// of at most `threshold²/8` (what a triangle of a grid at half the threshold has), in a
/// fixed order; `leaf` takes each with its area. A fat triangle of size `L` gives about
/// `(L/threshold)²` pieces, a sliver by its area (a sliver bridging a depth jump is no
/// surface: few samples, which the fit's gate leaves out).
fn bisect(corners: &[Point3; 3], threshold: f64, mut leaf: impl FnMut(&Piece, f64)) {
    let small = threshold * threshold / 8.0;
    let at = |b: &[f64; 3]| -> Point3 {
        Point3::from(corners[0].coords * b[0] + corners[1].coords * b[1] + corners[2].coords * b[2])
    };
    let mut stack: Vec<Piece> = vec![[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]];
    while let Some(piece) = stack.pop() {
        let p = piece.map(|b| at(&b));
        let len = [
            (p[1] - p[0]).norm(),
            (p[2] - p[1]).norm(),
            (p[0] - p[2]).norm(),
        ];
        let (k, longest) = (0..3).fold(
            (0, len[0]),
            |m, k| if len[k] > m.1 { (k, len[k]) } else { m },
        );
        let area = 0.5 * (p[1] - p[0]).cross(&(p[2] - p[0])).norm();
        // a NaN length or area (none in a valid mesh) ends the split too
        let splits = longest > threshold && area > small;
        if !splits {
            leaf(&piece, area);
            continue;
        }
        let (i, j, o) = (k, (k + 1) % 3, (k + 2) % 3);
        let mid: [f64; 3] = std::array::from_fn(|c| 0.5 * (piece[i][c] + piece[j][c]));
        // the second half first onto the stack, so that the first is split first
        stack.push([mid, piece[j], piece[o]]);
        stack.push([piece[i], mid, piece[o]]);
    }
}

/// How many pieces [`bisect`] makes of each coarse triangle at `threshold`, summed.
fn pieces(mesh: &TriMesh, longest: &[f64], threshold: f64) -> usize {
    let mut n = 0;
    for (t, l) in longest.iter().enumerate() {
        if *l > threshold {
            bisect(&mesh.triangle(t), threshold, |_, _| n += 1);
        }
    }
    n
}

/// The threshold actually used: `threshold`, grown until the interior samples number at most
/// `max`.
fn capped_threshold(mesh: &TriMesh, longest: &[f64], threshold: f64, max: usize) -> f64 {
    let mut th = threshold;
    loop {
        let total = pieces(mesh, longest, th);
        if total <= max {
            return th;
        }
        th *= 1.05 * (total as f64 / max.max(1) as f64).sqrt();
    }
}

/// The scan of a mesh (see the module doc): its points and their weights, and what it
/// became. `unreferenced` counts the file's vertices that no face used (lost before the mesh
/// was built); they are counted with the left-out vertices.
pub fn mesh_points(mesh: &TriMesh, unreferenced: usize) -> (Vec<Point3>, PointWeights) {
    mesh_points_with(mesh, coarse_edge(mesh), unreferenced)
}

/// [`mesh_points`] with the threshold of a coarse triangle given (mm, before the cap of
/// [`MAX_INTERIOR_SAMPLES`]).
pub fn mesh_points_with(
    mesh: &TriMesh,
    threshold: f64,
    unreferenced: usize,
) -> (Vec<Point3>, PointWeights) {
    let n_tri = mesh.triangles().len();
    let longest: Vec<f64> = (0..n_tri).map(|t| longest_edge(mesh, t)).collect();
    let threshold = capped_threshold(mesh, &longest, threshold, MAX_INTERIOR_SAMPLES);
    let mut share = vec![0.0; mesh.vertices().len()];
    let mut coarse = Vec::new();
    for (t, tri) in mesh.triangles().iter().enumerate() {
        if longest[t] > threshold {
            coarse.push(t);
            continue;
        }
        let third = mesh.area(t) / 3.0;
        for &v in tri {
            share[v as usize] += third;
        }
    }
    let mut points = Vec::new();
    let mut raw = Vec::new();
    let mut sources = Vec::new();
    let mut in_a_triangle = vec![false; share.len()];
    for tri in mesh.triangles() {
        for &v in tri {
            in_a_triangle[v as usize] = true;
        }
    }
    for (v, (&p, &a)) in mesh.vertices().iter().zip(&share).enumerate() {
        if a > 0.0 {
            points.push(p);
            raw.push(a);
            sources.push(Source::vertex(v as u32));
        }
    }
    let vertex_points = points.len();
    for &t in &coarse {
        let vertices = mesh.triangles()[t];
        let corners = mesh.triangle(t);
        bisect(&corners, threshold, |piece, area| {
            let coeffs: [f64; 3] =
                std::array::from_fn(|c| (piece[0][c] + piece[1][c] + piece[2][c]) / 3.0);
            let at = corners[0].coords * coeffs[0]
                + corners[1].coords * coeffs[1]
                + corners[2].coords * coeffs[2];
            points.push(Point3::from(at));
            raw.push(area);
            sources.push(Source { vertices, coeffs });
        });
    }
    let sampling = MeshSampling {
        vertices: mesh.vertices().len(),
        triangles: n_tri,
        area_mm2: mesh.total_area(),
        mean_edge_mm: mean_edge_length(mesh),
        vertex_points,
        vertices_left_out: unreferenced + in_a_triangle.iter().filter(|u| !**u).count(),
        coarse_edge_mm: threshold,
        coarse_triangles: coarse.len(),
        interior_samples: points.len() - vertex_points,
    };
    let total: f64 = raw.iter().sum();
    let scale = points.len() as f64 / total;
    let weights = PointWeights {
        weight: raw.iter().map(|a| a * scale).collect(),
        sources: (sampling.interior_samples > 0).then_some(sources),
        mesh: Some(sampling),
    };
    (points, weights)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Cuboid;

    /// The rectangle [0, 2] × [0, 1] in z = 0: the left half a grid of 0.5 mm squares, the
    /// right half one 1 mm square, each square split along its diagonal from (x, y) to
    /// (x + h, y + h).
    fn refined_half() -> TriMesh {
        let mut soup: Vec<[Point3; 3]> = Vec::new();
        let mut square = |x: f64, y: f64, h: f64| {
            let p = |dx: f64, dy: f64| Point3::new(x + dx, y + dy, 0.0);
            soup.push([p(0.0, 0.0), p(h, 0.0), p(h, h)]);
            soup.push([p(0.0, 0.0), p(h, h), p(0.0, h)]);
        };
        for i in 0..2 {
            for j in 0..2 {
                square(0.5 * i as f64, 0.5 * j as f64, 0.5);
            }
        }
        square(1.0, 0.0, 1.0);
        TriMesh::from_soup(&soup).unwrap().0
    }

    /// The area share of each point: its weight times the mean area per point.
    fn shares(points: &[Point3], w: &PointWeights, area: f64) -> Vec<(Point3, f64)> {
        let per = area / points.len() as f64;
        points
            .iter()
            .zip(&w.weight)
            .map(|(p, x)| (*p, x * per))
            .collect()
    }

    fn share_at(s: &[(Point3, f64)], x: f64, y: f64) -> f64 {
        s.iter()
            .find(|(p, _)| (p.x - x).abs() < 1e-12 && (p.y - y).abs() < 1e-12)
            .map(|(_, a)| *a)
            .unwrap_or_else(|| panic!("no point at ({x}, {y})"))
    }

    /// Vertex weights by hand: an inner vertex of the fine grid is a corner of six triangles
    /// of 1/8 mm² (h² = 1/4 mm²); the fine grid's corner (0, 0) of two (1/12); (0.5, 0) of
    /// three (1/8); the coarse square's corner (2, 0) of one of 1/2 mm² (1/6), (2, 1) of two
    /// (1/3); the seam vertex (1, 0) of one fine and two coarse triangles (1/24 + 1/3), (1, 1)
    /// of two fine and one coarse (1/12 + 1/6); the seam's middle (1, 0.5), a corner only of
    /// fine ones (three: 1/8). The weights sum to the area and average 1; no coarse triangle,
    /// no sample.
    #[test]
    fn vertex_weights_are_a_third_of_each_adjacent_triangle() {
        let m = refined_half();
        let (p, w) = mesh_points_with(&m, 10.0, 0);
        assert_eq!(p.len(), 9 + 2);
        assert_eq!(w.sources, None);
        let info = w.mesh.unwrap();
        assert_eq!((info.vertex_points, info.interior_samples), (11, 0));
        assert_eq!((info.coarse_triangles, info.vertices_left_out), (0, 0));
        let mean = w.weight.iter().sum::<f64>() / p.len() as f64;
        assert!((mean - 1.0).abs() < 1e-15, "{mean}");
        let s = shares(&p, &w, 2.0);
        let total: f64 = s.iter().map(|x| x.1).sum();
        assert!((total - 2.0).abs() < 1e-12, "{total}");
        let cases = [
            (0.5, 0.5, 0.25),
            (0.0, 0.0, 2.0 / 24.0),
            (0.5, 0.0, 3.0 / 24.0),
            (2.0, 0.0, 1.0 / 6.0),
            (2.0, 1.0, 1.0 / 3.0),
            (1.0, 0.0, 1.0 / 24.0 + 1.0 / 3.0),
            (1.0, 1.0, 2.0 / 24.0 + 1.0 / 6.0),
            (1.0, 0.5, 3.0 / 24.0),
        ];
        for (x, y, want) in cases {
            let got = share_at(&s, x, y);
            assert!((got - want).abs() < 1e-12, "({x}, {y}): {got} vs {want}");
        }
    }

    /// With a threshold between the fine triangles' longest edge (0.71 mm) and the coarse
    /// ones' (1.41 mm), each coarse triangle is bisected once along its hypotenuse (halves
    /// with edges 0.71, 0.71 and 1 mm) and sampled at the halves' centroids (1/4 mm² each);
    /// their corners keep only the fine triangles' shares ((2, 0) none: it is a measurement
    /// through the samples only). Each corner gets a third of each coarse triangle's area
    /// through the samples' coefficients, which sum to 1.
    #[test]
    fn coarse_triangles_are_sampled_at_the_centroids_of_their_pieces() {
        let m = refined_half();
        let (p, w) = mesh_points_with(&m, 1.0, 0);
        let info = w.mesh.unwrap();
        assert_eq!((info.coarse_triangles, info.interior_samples), (2, 4));
        // (1, 0), (1, 1) keep their fine shares; (2, 0), (2, 1) have none
        assert_eq!(info.vertex_points, 9);
        assert_eq!(p.len(), 9 + 4);
        let s = shares(&p, &w, 2.0);
        assert!((share_at(&s, 1.0, 0.0) - 1.0 / 24.0).abs() < 1e-12);
        // the first coarse triangle (1, 0), (2, 0), (2, 1) halved at (1.5, 0.5)
        assert!((share_at(&s, 1.5, 0.5 / 3.0) - 0.25).abs() < 1e-12);
        assert!((share_at(&s, 5.5 / 3.0, 0.5) - 0.25).abs() < 1e-12);
        let sources = w.sources.as_ref().unwrap();
        let mut through = std::collections::HashMap::new();
        for (k, src) in sources.iter().enumerate().skip(info.vertex_points) {
            assert!((s[k].1 - 0.25).abs() < 1e-12);
            assert!((src.coeffs.iter().sum::<f64>() - 1.0).abs() < 1e-15);
            assert!(src.coeffs.iter().all(|c| *c > 0.0));
            let at: nalgebra::Vector3<f64> = src
                .vertices
                .iter()
                .zip(src.coeffs)
                .map(|(v, c)| m.vertices()[*v as usize].coords * c)
                .sum();
            assert!((at - p[k].coords).norm() < 1e-12);
            for (v, c) in src.vertices.iter().zip(src.coeffs) {
                *through.entry(*v).or_insert(0.0) += c * s[k].1;
            }
        }
        // the corners (2, 0) and (1, 1) are in one coarse triangle, (1, 0) and (2, 1) in two
        let by_pos = |x: f64, y: f64| {
            let v = m
                .vertices()
                .iter()
                .position(|q| q.x == x && q.y == y)
                .unwrap() as u32;
            through[&v]
        };
        assert!((by_pos(2.0, 0.0) - 1.0 / 6.0).abs() < 1e-12);
        assert!((by_pos(1.0, 0.0) - 1.0 / 3.0).abs() < 1e-12);
        assert!((by_pos(2.0, 1.0) - 1.0 / 3.0).abs() < 1e-12);
        assert!((by_pos(1.0, 1.0) - 1.0 / 6.0).abs() < 1e-12);
        // vertex points are their own source
        assert_eq!(sources[0], Source::vertex(0));
    }

    /// A CAD-like cube of 12 triangles: every triangle is coarse at the default threshold
    /// (1/50 of the diagonal, 0.35 mm for a 10 mm cube). Bisecting a right isosceles
    /// triangle gives two of them with the hypotenuse shorter by √2, so each face triangle
    /// (hypotenuse 14.1 mm) becomes `2^k` equal pieces, `k` the first with `14.1/√2^k ≤ 0.35`
    /// (11). Its corners are no points, the samples cover the faces by area (a sixth each)
    /// and stay off the edges. Vertices in no triangle are counted as left out, and the same
    /// mesh gives the same points.
    #[test]
    fn a_cad_like_mesh_is_sampled_inside_its_triangles() {
        let cube = TriMesh::cuboid(&Cuboid::new([0.0; 3], [10.0; 3]).unwrap());
        let (p, w) = mesh_points(&cube, 3);
        let info = w.mesh.unwrap();
        let th = 10.0 * 3f64.sqrt() / 50.0;
        assert!((info.coarse_edge_mm - th).abs() < 1e-12);
        let k = (2.0 * (10.0 * 2f64.sqrt() / th).log2()).ceil() as u32;
        assert_eq!(k, 11);
        assert_eq!(info.coarse_triangles, 12);
        assert_eq!(info.interior_samples, 12 << k);
        assert_eq!((info.vertex_points, info.vertices_left_out), (0, 3));
        assert!(w.weight.iter().all(|x| (x - 1.0).abs() < 1e-12));
        let top = p.iter().filter(|q| (q.z - 10.0).abs() < 1e-9).count();
        assert_eq!(top, 2 << k);
        for q in &p {
            let off_edge = (0..3)
                .filter(|k| q[*k].abs() < 1e-9 || (q[*k] - 10.0).abs() < 1e-9)
                .count();
            assert_eq!(off_edge, 1, "{q}");
        }
        assert_eq!(mesh_points(&cube, 3), (p, w));
    }

    /// A sliver 10 mm long and 0.1 mm wide (0.5 mm²) is cut by its area, not its length: at a
    /// 1 mm threshold into pieces of at most 1/8 mm² (4 here; equal triangles of 1 mm would
    /// take 100), the areas summing to the sliver's. A fat triangle is cut until no edge
    /// exceeds the threshold.
    #[test]
    fn a_sliver_is_cut_along_its_length() {
        let corners = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(10.0, 0.0, 0.0),
            Point3::new(3.0, 0.1, 0.0),
        ];
        let at = |b: &[f64; 3]| {
            corners[0].coords * b[0] + corners[1].coords * b[1] + corners[2].coords * b[2]
        };
        let (mut n, mut area, mut longest) = (0, 0.0, 0.0f64);
        bisect(&corners, 1.0, |piece, a| {
            n += 1;
            area += a;
            for k in 0..3 {
                longest = longest.max((at(&piece[k]) - at(&piece[(k + 1) % 3])).norm());
            }
        });
        assert_eq!(n, 4);
        assert!((area - 0.5).abs() < 1e-12, "{area}");
        assert!(longest > 1.0, "{longest}");
        let fat = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(4.0, 0.0, 0.0),
            Point3::new(2.0, 3.0, 0.0),
        ];
        let (mut n, mut longest, mut area) = (0, 0.0f64, 0.0);
        bisect(&fat, 1.0, |piece, a| {
            n += 1;
            area += a;
            let p =
                piece.map(|b| fat[0].coords * b[0] + fat[1].coords * b[1] + fat[2].coords * b[2]);
            for k in 0..3 {
                longest = longest.max((p[k] - p[(k + 1) % 3]).norm());
            }
        });
        // at least the area over that of the largest piece with edges of 1 mm (√3/4 mm²)
        assert!(longest <= 1.0 && (14..=64).contains(&n), "{n} {longest}");
        assert!((area - 6.0).abs() < 1e-12, "{area}");
    }

    /// Over the cap, the threshold grows until the samples fit; a vertex only in degenerate
    /// (dropped) faces is left out.
    #[test]
    fn the_samples_are_capped_and_vertices_without_area_left_out() {
        let cube = TriMesh::cuboid(&Cuboid::new([0.0; 3], [10.0; 3]).unwrap());
        let longest: Vec<f64> = (0..12).map(|t| longest_edge(&cube, t)).collect();
        let th = capped_threshold(&cube, &longest, 0.1, 1000);
        let n = pieces(&cube, &longest, th);
        assert!(n <= 1000 && n > 100 && th > 0.1, "{th} {n}");
        assert_eq!(capped_threshold(&cube, &longest, 20.0, 0), 20.0);
        let v = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(5.0, 5.0, 5.0),
        ];
        let m = TriMesh::new(v, vec![[0, 1, 2]]).unwrap();
        let (p, w) = mesh_points_with(&m, 10.0, 0);
        assert_eq!(p.len(), 3);
        assert_eq!(w.mesh.unwrap().vertices_left_out, 1);
        assert_eq!(w.weight, vec![1.0; 3]);
    }
}
