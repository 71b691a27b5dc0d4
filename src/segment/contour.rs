//! Outer contours of binary masks and their polygon approximation.

/// The outer boundary of the first foreground component found in row-major
/// order, as pixel coordinates in tracing order (Moore-neighbour tracing).
pub fn trace_outer_contour(bitmap: &[bool], width: usize, height: usize) -> Vec<[f64; 2]> {
    let at = |x: i64, y: i64| {
        x >= 0 && y >= 0 && (x as usize) < width && (y as usize) < height && bitmap[y as usize * width + x as usize]
    };
    let Some(start) = bitmap.iter().position(|&b| b) else { return Vec::new() };
    let start = ((start % width) as i64, (start / width) as i64);
    // Clockwise neighbours starting west.
    const DIRS: [(i64, i64); 8] = [(-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1)];
    let mut contour = vec![[start.0 as f64, start.1 as f64]];
    let mut current = start;
    let mut backtrack = 0usize; // we entered `start` from the west (the pixel there is background)
    let limit = 4 * bitmap.len() + 8;
    for _ in 0..limit {
        let mut next = None;
        for k in 0..8 {
            let dir = (backtrack + k) % 8;
            let (dx, dy) = DIRS[dir];
            if at(current.0 + dx, current.1 + dy) {
                next = Some(((current.0 + dx, current.1 + dy), dir));
                break;
            }
        }
        let Some((pixel, dir)) = next else { break }; // isolated pixel
                                                      // Resume scanning from the neighbour after the one we came from.
        backtrack = (dir + 5) % 8;
        current = pixel;
        if current == start {
            break;
        }
        contour.push([current.0 as f64, current.1 as f64]);
    }
    contour
}

/// Douglas–Peucker simplification of a closed polygon: the vertices that keep
/// every contour point within `tolerance` pixels of the simplified outline.
pub fn douglas_peucker(closed: &[[f64; 2]], tolerance: f64) -> Vec<[f64; 2]> {
    if closed.len() < 4 {
        return closed.to_vec();
    }
    // Split the closed curve at its two mutually farthest-apart points (approximately:
    // the first point and the point farthest from it).
    let far = (0..closed.len())
        .max_by(|&a, &b| dist2(closed[0], closed[a]).total_cmp(&dist2(closed[0], closed[b])))
        .unwrap_or(0);
    let mut keep = vec![false; closed.len()];
    keep[0] = true;
    keep[far] = true;
    simplify(closed, 0, far, tolerance, &mut keep);
    let wrapped: Vec<[f64; 2]> = closed[far..].iter().chain(std::iter::once(&closed[0])).copied().collect();
    let mut keep_wrapped = vec![false; wrapped.len()];
    simplify(&wrapped, 0, wrapped.len() - 1, tolerance, &mut keep_wrapped);
    for (i, k) in keep_wrapped.iter().enumerate().take(wrapped.len() - 1) {
        if *k {
            keep[far + i] = true;
        }
    }
    closed.iter().zip(keep).filter(|(_, k)| *k).map(|(p, _)| *p).collect()
}

fn simplify(points: &[[f64; 2]], first: usize, last: usize, tolerance: f64, keep: &mut [bool]) {
    if last <= first + 1 {
        return;
    }
    let (a, b) = (points[first], points[last]);
    let (index, distance) = (first + 1..last)
        .map(|i| (i, segment_distance(points[i], a, b)))
        .max_by(|x, y| x.1.total_cmp(&y.1))
        .expect("at least one point between first and last");
    if distance > tolerance {
        keep[index] = true;
        simplify(points, first, index, tolerance, keep);
        simplify(points, index, last, tolerance, keep);
    }
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let length2 = dx * dx + dy * dy;
    if length2 == 0.0 {
        return dist2(p, a).sqrt();
    }
    let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / length2).clamp(0.0, 1.0);
    dist2(p, [a[0] + t * dx, a[1] + t * dy]).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rectangle_contour_simplifies_to_its_four_corners() {
        let (w, h) = (12, 8);
        let mut bitmap = vec![false; w * h];
        for y in 2..6 {
            for x in 3..10 {
                bitmap[y * w + x] = true;
            }
        }
        let contour = trace_outer_contour(&bitmap, w, h);
        assert_eq!(contour.len(), 2 * (7 + 4) - 4, "every boundary pixel once");
        let mut corners = douglas_peucker(&contour, 0.5);
        corners.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert_eq!(corners, vec![[3.0, 2.0], [3.0, 5.0], [9.0, 2.0], [9.0, 5.0]]);
    }

    #[test]
    fn single_pixel_and_empty_masks() {
        assert_eq!(trace_outer_contour(&[false, true, false, false], 2, 2), vec![[1.0, 0.0]]);
        assert!(trace_outer_contour(&[false; 4], 2, 2).is_empty());
    }
}
