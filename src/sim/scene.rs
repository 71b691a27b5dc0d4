//! A textured world of planes, rectangles, boxes and cylinders, ray-cast by both
//! the camera and the LiDAR. World coordinates are the LiDAR frame (x forward,
//! y left, z up, metres), with the sensor at the origin.

use super::texture::{luminance, Blob, Rgb, Texture};
use nalgebra::{Point3, Unit, Vector3};
use rand::Rng;
use rand_pcg::Pcg64Mcg;

/// Surface appearance for both sensors.
#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    pub texture: Texture,
    /// LiDAR reflectivity = clamp(gain · luminance(albedo) + offset, 0, 1):
    /// correlated with what the camera sees, but not the same (paints that look
    /// alike can reflect the near-infrared laser differently).
    pub reflectivity_gain: f32,
    pub reflectivity_offset: f32,
}

impl Material {
    pub fn albedo(&self, u: f32, v: f32) -> Rgb {
        self.texture.albedo(u, v)
    }

    pub fn reflectivity(&self, u: f32, v: f32) -> f32 {
        (self.reflectivity_gain * luminance(self.albedo(u, v)) + self.reflectivity_offset).clamp(0.0, 1.0)
    }
}

/// Geometric primitives.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// The infinite horizontal plane z = `height`; (u, v) = (x, y).
    Ground { height: f64 },
    /// A double-sided rectangle centred at `centre` spanning ±`half_u` along
    /// `u_axis` and ±`half_v` along `v_axis` (orthonormal).
    Rect { centre: Point3<f64>, u_axis: Vector3<f64>, v_axis: Vector3<f64>, half_u: f64, half_v: f64 },
    /// A box standing on its base, rotated by `yaw` about z.
    Cuboid { base_centre: Point3<f64>, half_extents: Vector3<f64>, yaw: f64 },
    /// A vertical capped cylinder standing on its base.
    Cylinder { base_centre: Point3<f64>, radius: f64, height: f64 },
}

#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    pub shape: Shape,
    pub material: Material,
}

/// A ray–surface intersection.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    /// Distance along the (unit) ray direction.
    pub distance: f64,
    /// Unit normal facing the ray origin.
    pub normal: Vector3<f64>,
    /// Surface coordinates (m) for texturing.
    pub uv: [f32; 2],
    /// Index of the object hit in [`Scene::objects`].
    pub object: usize,
}

/// The world: objects and the light.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub objects: Vec<Object>,
    /// Unit vector towards the sun.
    pub sun: Unit<Vector3<f64>>,
    pub ambient: f32,
    /// How far the rig has driven forward (along LiDAR x, m) from where the
    /// scene was laid out: every ray starts that much further on, so the
    /// world, its textures with it, moves past both sensors as it would.
    pub driven_m: f64,
}

const EPSILON: f64 = 1e-9;

impl Shape {
    fn intersect(&self, origin: &Point3<f64>, direction: &Vector3<f64>) -> Option<(f64, Vector3<f64>, [f32; 2])> {
        match self {
            Shape::Ground { height } => {
                if direction.z.abs() < EPSILON {
                    return None;
                }
                let t = (height - origin.z) / direction.z;
                (t > EPSILON).then(|| {
                    let p = origin + direction * t;
                    (t, Vector3::z(), [p.x as f32, p.y as f32])
                })
            }
            Shape::Rect { centre, u_axis, v_axis, half_u, half_v } => {
                let normal = u_axis.cross(v_axis);
                let denominator = normal.dot(direction);
                if denominator.abs() < EPSILON {
                    return None;
                }
                let t = normal.dot(&(centre - origin)) / denominator;
                if t <= EPSILON {
                    return None;
                }
                let local = origin + direction * t - centre;
                let (u, v) = (local.dot(u_axis), local.dot(v_axis));
                (u.abs() <= *half_u && v.abs() <= *half_v).then_some((
                    t,
                    normal,
                    [(u + half_u) as f32, (v + half_v) as f32],
                ))
            }
            Shape::Cuboid { base_centre, half_extents, yaw } => {
                // Into the box frame: centred, axis-aligned.
                let (s, c) = yaw.sin_cos();
                let to_local = |v: Vector3<f64>| Vector3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z);
                let centre = base_centre + Vector3::new(0.0, 0.0, half_extents.z);
                let o = to_local(origin - centre);
                let d = to_local(*direction);
                let (mut t_near, mut t_far, mut axis_near, mut axis_far) = (f64::NEG_INFINITY, f64::INFINITY, 0, 0);
                for axis in 0..3 {
                    if d[axis].abs() < EPSILON {
                        if o[axis].abs() > half_extents[axis] {
                            return None;
                        }
                        continue;
                    }
                    let t1 = (-half_extents[axis] - o[axis]) / d[axis];
                    let t2 = (half_extents[axis] - o[axis]) / d[axis];
                    let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                    if lo > t_near {
                        t_near = lo;
                        axis_near = axis;
                    }
                    if hi < t_far {
                        t_far = hi;
                        axis_far = axis;
                    }
                }
                if t_near > t_far || t_far <= EPSILON {
                    return None;
                }
                let (t, axis) = if t_near > EPSILON { (t_near, axis_near) } else { (t_far, axis_far) };
                let p = o + d * t;
                let mut n_local = Vector3::zeros();
                n_local[axis] = p[axis].signum();
                let normal = Vector3::new(c * n_local.x - s * n_local.y, s * n_local.x + c * n_local.y, n_local.z);
                // Texture coordinates: the two in-face axes, from the face's corner.
                let (a, b) = match axis {
                    0 => (1, 2),
                    1 => (0, 2),
                    _ => (0, 1),
                };
                let uv = [(p[a] + half_extents[a]) as f32, (p[b] + half_extents[b]) as f32];
                Some((t, normal, uv))
            }
            Shape::Cylinder { base_centre, radius, height } => {
                let o = origin - base_centre;
                let mut best: Option<(f64, Vector3<f64>, [f32; 2])> = None;
                let a = direction.x * direction.x + direction.y * direction.y;
                if a > EPSILON {
                    let b = 2.0 * (o.x * direction.x + o.y * direction.y);
                    let c = o.x * o.x + o.y * o.y - radius * radius;
                    let disc = b * b - 4.0 * a * c;
                    if disc >= 0.0 {
                        let sq = disc.sqrt();
                        for t in [(-b - sq) / (2.0 * a), (-b + sq) / (2.0 * a)] {
                            let z = o.z + direction.z * t;
                            if t > EPSILON && (0.0..=*height).contains(&z) {
                                let p = o + direction * t;
                                let normal = Vector3::new(p.x, p.y, 0.0) / *radius;
                                let angle = p.y.atan2(p.x);
                                best = Some((t, normal, [(angle * radius) as f32, z as f32]));
                                break;
                            }
                        }
                    }
                }
                if direction.z.abs() > EPSILON {
                    let t = (height - o.z) / direction.z;
                    let p = o + direction * t;
                    if t > EPSILON && p.x * p.x + p.y * p.y <= radius * radius && best.is_none_or(|(bt, _, _)| t < bt) {
                        best = Some((t, Vector3::z(), [p.x as f32, p.y as f32]));
                    }
                }
                best
            }
        }
    }

    /// How far the point (`x`, `y`) lies, horizontally, from the ground the
    /// shape stands on (0 inside it); `None` for what a vehicle drives over:
    /// the ground and rectangles lying flat (lane markings).
    fn footprint_distance(&self, x: f64, y: f64) -> Option<f64> {
        let at = Vector3::new(x, y, 0.0);
        match self {
            Shape::Ground { .. } => None,
            Shape::Rect { centre, u_axis, v_axis, half_u, half_v } => {
                // A standing rectangle (its normal horizontal) has for footprint the segment
                // along its horizontal axis.
                if u_axis.cross(v_axis).z.abs() > EPSILON {
                    return None;
                }
                let (along, half) = if u_axis.z.abs() < EPSILON { (u_axis, half_u) } else { (v_axis, half_v) };
                let r = at - Vector3::new(centre.x, centre.y, 0.0);
                let t = r.dot(along).clamp(-half, *half);
                Some((r - along * t).xy().norm())
            }
            Shape::Cuboid { base_centre, half_extents, yaw } => {
                let r = at - Vector3::new(base_centre.x, base_centre.y, 0.0);
                let (sin, cos) = yaw.sin_cos();
                let local = [cos * r.x + sin * r.y, -sin * r.x + cos * r.y];
                let outside = [(local[0].abs() - half_extents.x).max(0.0), (local[1].abs() - half_extents.y).max(0.0)];
                Some(outside[0].hypot(outside[1]))
            }
            Shape::Cylinder { base_centre, radius, .. } => {
                Some(((x - base_centre.x).hypot(y - base_centre.y) - radius).max(0.0))
            }
        }
    }
}

/// How far apart [`Scene::with_road`] wants its road's points (m): an object
/// can come at most half of it nearer than asked between two.
pub const ROAD_SAMPLE_M: f64 = 0.05;
/// Half a cleared road's width (m): a car's half width, 0.9 m, and 0.6 m to spare.
pub const ROAD_HALF_WIDTH_M: f64 = 1.5;
/// How far a road goes on beyond where a drive ends (m): its last views look ahead.
pub const ROAD_AHEAD_M: f64 = 2.0;

impl Scene {
    /// The same world with a road cleared along `road` (points of the rig's
    /// path on the ground, in the scene's layout coordinates, at most
    /// [`ROAD_SAMPLE_M`] apart): every object standing within
    /// `half_width_m` of one of them removed. [`Scene::generate`] lays its
    /// world out around a rig standing at the origin, with objects straight
    /// ahead from 4 m; a rig driven through it unchanged passes through them,
    /// and its sensors see a box from inside, or its face filling the view
    /// from a few centimetres, which no vehicle does.
    pub fn with_road(&self, road: impl IntoIterator<Item = Point3<f64>>, half_width_m: f64) -> Self {
        let road: Vec<Point3<f64>> = road.into_iter().collect();
        let in_the_way =
            |shape: &Shape| road.iter().any(|p| shape.footprint_distance(p.x, p.y).is_some_and(|d| d < half_width_m));
        let objects = self.objects.iter().filter(|object| !in_the_way(&object.shape)).cloned().collect();
        Self { objects, ..self.clone() }
    }

    /// The world as a rig driving straight along LiDAR x from `from_m` to
    /// `to_m` sees it (`to_m < from_m`: reversing): with a road cleared over
    /// the drive and [`ROAD_AHEAD_M`] on, [`ROAD_HALF_WIDTH_M`] either side;
    /// for a rig standing still (`from_m == to_m`), as laid out.
    pub fn with_road_driven(&self, from_m: f64, to_m: f64) -> Self {
        if from_m == to_m {
            return self.clone();
        }
        let length = to_m - from_m + ROAD_AHEAD_M.copysign(to_m - from_m);
        let road = Self::road_along(|s| Point3::new(from_m + s, 0.0, 0.0), length);
        self.with_road(road, ROAD_HALF_WIDTH_M)
    }

    /// Points every [`ROAD_SAMPLE_M`] or closer along `path` (its point `s`
    /// metres along, for `s` in 0..=`length_m`), for [`Scene::with_road`].
    pub fn road_along(path: impl Fn(f64) -> Point3<f64>, length_m: f64) -> Vec<Point3<f64>> {
        let samples = (length_m.abs() / ROAD_SAMPLE_M).ceil().max(1.0) as usize;
        (0..=samples).map(|k| path(length_m * k as f64 / samples as f64)).collect()
    }

    /// How far `cloud`'s points lie from the scene's surfaces along their
    /// rays from the rig's LiDAR (median, m): what a cloud deskewed into the
    /// LiDAR frame where this scene has the rig should show as none.
    #[cfg(test)]
    pub(crate) fn median_off_surface(&self, cloud: &crate::cloud::PointCloud) -> f64 {
        self.median_off_surface_from(&nalgebra::Isometry3::identity(), cloud)
    }

    /// [`Scene::median_off_surface`] of a cloud in the LiDAR frame of a rig
    /// at `rig` (its pose in the frame this scene has the rig in, as
    /// `sim::lidar::scan_from` takes it).
    #[cfg(test)]
    pub(crate) fn median_off_surface_from(
        &self,
        rig: &nalgebra::Isometry3<f64>,
        cloud: &crate::cloud::PointCloud,
    ) -> f64 {
        let origin = Point3::from(rig.translation.vector);
        let mut off: Vec<f64> = (cloud.points.iter())
            .filter_map(|p| {
                let ray = rig * p.cast::<f64>() - origin;
                let hit = self.intersect(&origin, &Unit::new_normalize(ray))?;
                Some((hit.distance - ray.norm()).abs())
            })
            .collect();
        off.sort_by(f64::total_cmp);
        off.get(off.len() / 2).copied().unwrap_or(f64::NAN)
    }

    /// The same world with the rig `metres` further forward.
    pub fn driven(&self, metres: f64) -> Self {
        Self { driven_m: self.driven_m + metres, ..self.clone() }
    }

    /// The nearest hit of a ray from `origin` (in the rig's LiDAR frame)
    /// with a unit `direction`, if any.
    pub fn intersect(&self, origin: &Point3<f64>, direction: &Vector3<f64>) -> Option<Hit> {
        let origin = &(origin + Vector3::x() * self.driven_m);
        let mut nearest: Option<Hit> = None;
        for (index, object) in self.objects.iter().enumerate() {
            if let Some((distance, normal, uv)) = object.shape.intersect(origin, direction) {
                if nearest.is_none_or(|h| distance < h.distance) {
                    let facing = if normal.dot(direction) > 0.0 { -normal } else { normal };
                    nearest = Some(Hit { distance, normal: facing, uv, object: index });
                }
            }
        }
        nearest
    }

    pub fn material(&self, hit: &Hit) -> &Material {
        &self.objects[hit.object].material
    }

    /// Generates a deterministic world for `seed`: a walled courtyard with
    /// boxes, poles, cylinders and posters, populated all around the sensor
    /// (the Mid-360 sees 360°) and densest in front of it, where the camera looks.
    pub fn generate(seed: u64) -> Self {
        let mut rng = Pcg64Mcg::new(0xcafe_f00d_d15e_a5e5 ^ u128::from(seed).wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let mut objects = Vec::new();
        let ground_height = -rng.random_range(1.5..2.0);
        let colour = |rng: &mut Pcg64Mcg| -> Rgb {
            [rng.random_range(0.05..0.95), rng.random_range(0.05..0.95), rng.random_range(0.05..0.95)]
        };
        let material = |rng: &mut Pcg64Mcg, texture: Texture| Material {
            texture,
            reflectivity_gain: rng.random_range(0.5..1.1),
            reflectivity_offset: rng.random_range(-0.05..0.15),
        };

        // Ground: noisy asphalt with painted lines (retro-reflective paint is bright for the LiDAR).
        let asphalt = Texture::Noisy { base: [0.22, 0.22, 0.24], scale: 0.7, amount: 0.3, seed: rng.random() };
        objects.push(Object {
            shape: Shape::Ground { height: ground_height },
            material: Material { texture: asphalt, reflectivity_gain: 0.9, reflectivity_offset: 0.02 },
        });
        for lane in 0..rng.random_range(1..3) {
            let y = rng.random_range(-4.0..4.0) + lane as f64 * 3.5;
            objects.push(Object {
                shape: Shape::Rect {
                    centre: Point3::new(15.0, y, ground_height + 0.002),
                    u_axis: Vector3::x(),
                    v_axis: Vector3::y(),
                    half_u: 14.0,
                    half_v: 0.08,
                },
                material: Material {
                    texture: Texture::Stripes { a: [0.9, 0.9, 0.85], b: [0.22, 0.22, 0.24], width: 1.5 },
                    reflectivity_gain: 1.0,
                    reflectivity_offset: 0.05,
                },
            });
        }

        // Courtyard walls (front, back, left, right), each with its own facade texture.
        let front = rng.random_range(22.0..32.0);
        let back = -rng.random_range(10.0..20.0);
        let left = rng.random_range(9.0..16.0);
        let right = -rng.random_range(9.0..16.0);
        let wall_height = rng.random_range(6.0..12.0);
        let walls = [
            (Point3::new(front, (left + right) / 2.0, 0.0), Vector3::y(), (left - right) / 2.0),
            (Point3::new(back, (left + right) / 2.0, 0.0), Vector3::y(), (left - right) / 2.0),
            (Point3::new((front + back) / 2.0, left, 0.0), Vector3::x(), (front - back) / 2.0),
            (Point3::new((front + back) / 2.0, right, 0.0), Vector3::x(), (front - back) / 2.0),
        ];
        for (base, along, half_width) in walls {
            let texture = match rng.random_range(0..3) {
                0 => Texture::Checker { a: colour(&mut rng), b: colour(&mut rng), size: rng.random_range(1.0..2.5) },
                1 => Texture::Stripes { a: colour(&mut rng), b: colour(&mut rng), width: rng.random_range(0.8..2.0) },
                _ => Texture::Noisy {
                    base: colour(&mut rng),
                    scale: rng.random_range(0.5..2.0),
                    amount: 0.35,
                    seed: rng.random(),
                },
            };
            let centre = Point3::new(base.x, base.y, ground_height + wall_height / 2.0);
            let rect = Shape::Rect {
                centre,
                u_axis: along,
                v_axis: Vector3::z(),
                half_u: half_width,
                half_v: wall_height / 2.0,
            };
            objects.push(Object { shape: rect, material: material(&mut rng, texture) });
        }

        // Posters on the front wall: high-contrast shapes.
        for _ in 0..rng.random_range(2..5) {
            let (w, h) = (rng.random_range(1.5..4.0), rng.random_range(1.0..3.0));
            let centre = Point3::new(
                front - 0.02,
                rng.random_range(right + w..left - w),
                ground_height + rng.random_range(1.0 + h / 2.0..wall_height - h / 2.0),
            );
            let texture = poster(&mut rng, w, h);
            let shape =
                Shape::Rect { centre, u_axis: Vector3::y(), v_axis: Vector3::z(), half_u: w / 2.0, half_v: h / 2.0 };
            objects.push(Object { shape, material: material(&mut rng, texture) });
        }

        // Boxes and cylinders: most in the camera's view cone, some all around.
        let in_view = |rng: &mut Pcg64Mcg| -> (f64, f64) {
            let x = rng.random_range(4.0..front - 3.0);
            let y = rng.random_range(-0.55..0.55) * x;
            (x, y.clamp(right + 1.0, left - 1.0))
        };
        let anywhere = |rng: &mut Pcg64Mcg| -> (f64, f64) {
            loop {
                let (x, y) = (rng.random_range(back + 2.0..front - 2.0), rng.random_range(right + 1.5..left - 1.5));
                if x * x + y * y > 9.0 {
                    return (x, y);
                }
            }
        };
        for i in 0..rng.random_range(7..12) {
            let (x, y) = if i % 3 == 2 { anywhere(&mut rng) } else { in_view(&mut rng) };
            let half: Vector3<f64> =
                Vector3::new(rng.random_range(0.3..1.5), rng.random_range(0.3..1.5), rng.random_range(0.3..1.4));
            let texture = match rng.random_range(0..3) {
                0 => Texture::Uniform(colour(&mut rng)),
                1 => Texture::Checker { a: colour(&mut rng), b: colour(&mut rng), size: rng.random_range(0.2..0.6) },
                _ => poster(&mut rng, 2.0 * half.x.max(half.y), 2.0 * half.z),
            };
            let shape = Shape::Cuboid {
                base_centre: Point3::new(x, y, ground_height),
                half_extents: half,
                yaw: rng.random_range(-0.8..0.8),
            };
            objects.push(Object { shape, material: material(&mut rng, texture) });
        }
        for i in 0..rng.random_range(4..8) {
            let (x, y) = if i % 2 == 1 { anywhere(&mut rng) } else { in_view(&mut rng) };
            let pole = rng.random_bool(0.5);
            let (radius, height) = if pole {
                (rng.random_range(0.06..0.15), rng.random_range(3.0..6.0))
            } else {
                (rng.random_range(0.3..0.7), rng.random_range(0.8..1.6))
            };
            let texture = if pole {
                Texture::Stripes { a: colour(&mut rng), b: colour(&mut rng), width: 0.1 }
            } else {
                Texture::Uniform(colour(&mut rng))
            };
            let shape = Shape::Cylinder { base_centre: Point3::new(x, y, ground_height), radius, height };
            objects.push(Object { shape, material: material(&mut rng, texture) });
        }

        let sun = Unit::new_normalize(Vector3::new(
            rng.random_range(-0.5..0.8),
            rng.random_range(-0.8..0.8),
            rng.random_range(0.5..1.2),
        ));
        Scene { objects, sun, ambient: rng.random_range(0.3..0.45), driven_m: 0.0 }
    }
}

/// A poster texture of `w × h` metres: a background and a few coloured shapes.
fn poster(rng: &mut Pcg64Mcg, w: f64, h: f64) -> Texture {
    let c = |rng: &mut Pcg64Mcg| {
        [rng.random_range(0.05..0.95f32), rng.random_range(0.05..0.95f32), rng.random_range(0.05..0.95f32)]
    };
    let background = c(rng);
    let count = 2 + (w * h) as usize % 3;
    let mut blobs = Vec::with_capacity(count);
    for _ in 0..count {
        let colour = c(rng);
        let half_size = [rng.random_range(0.12..0.35) * w as f32, rng.random_range(0.12..0.35) * h as f32];
        let centre = [
            rng.random_range(half_size[0]..w as f32 - half_size[0]),
            rng.random_range(half_size[1]..h as f32 - half_size[1]),
        ];
        blobs.push(Blob { centre, half_size, round: rng.random_bool(0.4), colour });
    }
    Texture::Poster { background, blobs }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn single(shape: Shape) -> Scene {
        let material =
            Material { texture: Texture::Uniform([0.5; 3]), reflectivity_gain: 1.0, reflectivity_offset: 0.0 };
        Scene { objects: vec![Object { shape, material }], sun: Vector3::z_axis(), ambient: 0.3, driven_m: 0.0 }
    }

    #[test]
    fn ray_hits_ground_at_hand_computed_distance() {
        let scene = single(Shape::Ground { height: -2.0 });
        let d = Vector3::new(1.0, 0.0, -1.0).normalize();
        let hit = scene.intersect(&Point3::origin(), &d).unwrap();
        assert_relative_eq!(hit.distance, 2.0 * 2f64.sqrt(), epsilon = 1e-12);
        assert_relative_eq!(hit.normal, Vector3::z());
        assert!(scene.intersect(&Point3::origin(), &Vector3::z()).is_none());
    }

    #[test]
    fn ray_hits_rotated_box_front_face() {
        let scene = single(Shape::Cuboid {
            base_centre: Point3::new(10.0, 0.0, -1.0),
            half_extents: Vector3::new(1.0, 1.0, 1.0),
            yaw: 0.0,
        });
        let hit = scene.intersect(&Point3::origin(), &Vector3::x()).unwrap();
        assert_relative_eq!(hit.distance, 9.0, epsilon = 1e-12);
        assert_relative_eq!(hit.normal, -Vector3::x(), epsilon = 1e-12);
        // Rotated by 45°, the nearest point along x is the edge at 10 − √2.
        let rotated = single(Shape::Cuboid {
            base_centre: Point3::new(10.0, 0.0, -1.0),
            half_extents: Vector3::new(1.0, 1.0, 1.0),
            yaw: std::f64::consts::FRAC_PI_4,
        });
        assert_relative_eq!(
            rotated.intersect(&Point3::origin(), &Vector3::x()).unwrap().distance,
            10.0 - 2f64.sqrt(),
            epsilon = 1e-9
        );
    }

    #[test]
    fn driving_forward_brings_the_world_nearer_textures_and_all() {
        let cuboid = single(Shape::Cuboid {
            base_centre: Point3::new(10.0, 0.0, -1.0),
            half_extents: Vector3::new(1.0, 1.0, 1.0),
            yaw: 0.0,
        });
        let driven = cuboid.driven(2.5).driven(0.5);
        assert_relative_eq!(driven.intersect(&Point3::origin(), &Vector3::x()).unwrap().distance, 6.0, epsilon = 1e-12);
        // The ground's texture is fixed to the world, not to the rig.
        let ground = single(Shape::Ground { height: -1.0 });
        let down = Vector3::new(1.0, 0.0, -1.0).normalize();
        let (here, on) = (ground.intersect(&Point3::origin(), &down).unwrap(), ground.driven(3.0));
        let there = on.intersect(&Point3::origin(), &down).unwrap();
        assert_relative_eq!(there.distance, here.distance, epsilon = 1e-12);
        assert_relative_eq!(there.uv[0] - here.uv[0], 3.0, epsilon = 1e-5);
    }

    #[test]
    fn a_road_clears_what_stands_on_it_and_keeps_what_it_drives_over_or_past() {
        let material =
            Material { texture: Texture::Uniform([0.5; 3]), reflectivity_gain: 1.0, reflectivity_offset: 0.0 };
        let shapes = [
            Shape::Ground { height: -2.0 },
            // A lane marking lying on the road, driven over.
            Shape::Rect {
                centre: Point3::new(5.0, 0.0, -1.998),
                u_axis: Vector3::x(),
                v_axis: Vector3::y(),
                half_u: 5.0,
                half_v: 0.1,
            },
            // A box beside the road, turned so that its corner alone comes within 1.5 m of it.
            Shape::Cuboid {
                base_centre: Point3::new(4.0, 2.0, -2.0),
                half_extents: Vector3::new(0.5, 0.5, 1.0),
                yaw: std::f64::consts::FRAC_PI_4,
            },
            // A pole 2 m beside the road, left standing; on the turning road's arc.
            Shape::Cylinder { base_centre: Point3::new(3.0, -2.0, -2.0), radius: 0.1, height: 4.0 },
            // A wall across the road's end, and one along it 3 m off.
            Shape::Rect {
                centre: Point3::new(9.0, 0.0, 1.0),
                u_axis: Vector3::y(),
                v_axis: Vector3::z(),
                half_u: 4.0,
                half_v: 3.0,
            },
            Shape::Rect {
                centre: Point3::new(4.0, 3.0, 1.0),
                u_axis: Vector3::z(),
                v_axis: Vector3::x(),
                half_u: 3.0,
                half_v: 4.0,
            },
        ];
        let scene = Scene {
            objects: shapes.iter().map(|shape| Object { shape: shape.clone(), material: material.clone() }).collect(),
            sun: Vector3::z_axis(),
            ambient: 0.3,
            driven_m: 0.0,
        };
        let kept = |road: &Scene| -> Vec<usize> {
            road.objects.iter().filter_map(|o| shapes.iter().position(|s| *s == o.shape)).collect()
        };
        // The box's corner comes to 2 − √2·0.5 ≈ 1.29 m of the straight road.
        let ahead = |length| Scene::road_along(|s| Point3::new(s, 0.0, 0.0), length);
        let straight = scene.with_road(ahead(10.0), 1.5);
        assert_eq!(kept(&straight), vec![0, 1, 3, 5]);
        assert_eq!(kept(&scene.with_road(ahead(10.0), 1.2)), vec![0, 1, 2, 3, 5]);
        // Short of the wall across it, the road leaves the wall.
        assert_eq!(kept(&scene.with_road(ahead(7.4), 1.5)), vec![0, 1, 3, 4, 5]);
        // Turning right on a 4 m radius about (0, −4), the road passes the pole and clears it;
        // the wall along the left is then 3 m and more away.
        let arc = |s: f64| Point3::new(4.0 * (s / 4.0).sin(), -4.0 + 4.0 * (s / 4.0).cos(), 0.0);
        let right = scene.with_road(Scene::road_along(arc, 6.0), 1.5);
        assert_eq!(kept(&right), vec![0, 1, 2, 4, 5]);
        // A rig driving 8 m keeps the road on for 2 m more, one reversing keeps it behind,
        // one setting out 1 m past the wall across clears it, 3 m past leaves it; one standing
        // sees the scene as laid out.
        assert_eq!(scene.with_road_driven(0.0, 8.0), straight);
        assert_eq!(kept(&scene.with_road_driven(0.0, -8.0)), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(kept(&scene.with_road_driven(10.0, 20.0)), vec![0, 1, 2, 3, 5]);
        assert_eq!(kept(&scene.with_road_driven(12.0, 20.0)), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(scene.with_road_driven(3.0, 3.0), scene);
    }

    #[test]
    fn ray_hits_cylinder_side_and_cap() {
        let scene = single(Shape::Cylinder { base_centre: Point3::new(5.0, 0.0, -1.0), radius: 0.5, height: 2.0 });
        assert_relative_eq!(scene.intersect(&Point3::origin(), &Vector3::x()).unwrap().distance, 4.5, epsilon = 1e-12);
        let down = scene.intersect(&Point3::new(5.0, 0.0, 5.0), &-Vector3::z()).unwrap();
        assert_relative_eq!(down.distance, 4.0, epsilon = 1e-12);
        assert_relative_eq!(down.normal, Vector3::z());
    }

    #[test]
    fn rect_is_finite_and_double_sided() {
        let rect = Shape::Rect {
            centre: Point3::new(3.0, 0.0, 0.0),
            u_axis: Vector3::y(),
            v_axis: Vector3::z(),
            half_u: 1.0,
            half_v: 1.0,
        };
        let scene = single(rect);
        let hit = scene.intersect(&Point3::origin(), &Vector3::x()).unwrap();
        assert_relative_eq!(hit.distance, 3.0);
        assert!(hit.normal.x < 0.0, "normal faces the ray");
        assert!(scene.intersect(&Point3::new(6.0, 0.0, 0.0), &-Vector3::x()).unwrap().normal.x > 0.0);
        assert!(scene.intersect(&Point3::origin(), &Vector3::new(1.0, 1.0, 0.0).normalize()).is_none());
    }

    #[test]
    fn generation_is_deterministic_per_seed() {
        assert_eq!(Scene::generate(3), Scene::generate(3));
        assert_ne!(Scene::generate(3), Scene::generate(4));
    }

    #[test]
    fn every_horizontal_ray_hits_the_courtyard() {
        let scene = Scene::generate(11);
        for i in 0..360 {
            let a = (i as f64).to_radians();
            assert!(scene.intersect(&Point3::origin(), &Vector3::new(a.cos(), a.sin(), 0.0)).is_some(), "azimuth {i}°");
        }
    }
}
