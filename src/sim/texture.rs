//! Procedural surface textures (albedo, linear RGB in [0, 1]) evaluated at
//! surface coordinates in metres, so texture scale is physical and the same
//! for the camera and the LiDAR.

/// Linear RGB in [0, 1].
pub type Rgb = [f32; 3];

/// A rectangle or disc painted on a poster, in the poster's (u, v) metres.
#[derive(Debug, Clone, PartialEq)]
pub struct Blob {
    pub centre: [f32; 2],
    pub half_size: [f32; 2],
    pub round: bool,
    pub colour: Rgb,
}

impl Blob {
    fn contains(&self, u: f32, v: f32) -> bool {
        let du = (u - self.centre[0]) / self.half_size[0];
        let dv = (v - self.centre[1]) / self.half_size[1];
        if self.round {
            du * du + dv * dv <= 1.0
        } else {
            du.abs() <= 1.0 && dv.abs() <= 1.0
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Texture {
    Uniform(Rgb),
    /// Squares of `size` metres alternating between two colours.
    Checker {
        a: Rgb,
        b: Rgb,
        size: f32,
    },
    /// Bands of `width` metres along u.
    Stripes {
        a: Rgb,
        b: Rgb,
        width: f32,
    },
    /// A base colour modulated by smooth value noise of `scale` metres and `amount` contrast.
    Noisy {
        base: Rgb,
        scale: f32,
        amount: f32,
        seed: u32,
    },
    /// Shapes painted over a background; later blobs paint over earlier ones.
    Poster {
        background: Rgb,
        blobs: Vec<Blob>,
    },
}

impl Texture {
    /// Albedo at surface coordinates (u, v) in metres.
    pub fn albedo(&self, u: f32, v: f32) -> Rgb {
        match self {
            Texture::Uniform(c) => *c,
            Texture::Checker { a, b, size } => {
                let parity = ((u / size).floor() as i64 + (v / size).floor() as i64).rem_euclid(2);
                if parity == 0 {
                    *a
                } else {
                    *b
                }
            }
            Texture::Stripes { a, b, width } => {
                if ((u / width).floor() as i64).rem_euclid(2) == 0 {
                    *a
                } else {
                    *b
                }
            }
            Texture::Noisy { base, scale, amount, seed } => {
                let n = value_noise(u / scale, v / scale, *seed);
                let k = 1.0 + amount * (n - 0.5) * 2.0;
                base.map(|c| (c * k).clamp(0.0, 1.0))
            }
            Texture::Poster { background, blobs } => {
                blobs.iter().rev().find(|b| b.contains(u, v)).map_or(*background, |b| b.colour)
            }
        }
    }
}

/// Rec. 709 luminance of a linear RGB colour.
pub fn luminance(c: Rgb) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

fn hash(x: i32, y: i32, seed: u32) -> f32 {
    let mut h =
        (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841) ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    (h & 0x00ff_ffff) as f32 / 16_777_215.0
}

/// Smoothly interpolated lattice noise in [0, 1].
fn value_noise(u: f32, v: f32, seed: u32) -> f32 {
    let (x0, y0) = (u.floor(), v.floor());
    let (fx, fy) = (u - x0, v - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (x0 as i32, y0 as i32);
    let top = hash(xi, yi, seed) * (1.0 - sx) + hash(xi + 1, yi, seed) * sx;
    let bottom = hash(xi, yi + 1, seed) * (1.0 - sx) + hash(xi + 1, yi + 1, seed) * sx;
    top * (1.0 - sy) + bottom * sy
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checker_alternates_and_poster_paints_top_blob_last() {
        let checker = Texture::Checker { a: [1.0; 3], b: [0.0; 3], size: 0.5 };
        assert_eq!(checker.albedo(0.1, 0.1), [1.0; 3]);
        assert_eq!(checker.albedo(0.6, 0.1), [0.0; 3]);
        assert_eq!(checker.albedo(-0.1, 0.1), [0.0; 3]);
        let red = Blob { centre: [0.0, 0.0], half_size: [1.0, 1.0], round: false, colour: [1.0, 0.0, 0.0] };
        let blue = Blob { centre: [0.5, 0.0], half_size: [0.3, 0.3], round: true, colour: [0.0, 0.0, 1.0] };
        let poster = Texture::Poster { background: [0.5; 3], blobs: vec![red, blue] };
        assert_eq!(poster.albedo(0.5, 0.0), [0.0, 0.0, 1.0]);
        assert_eq!(poster.albedo(-0.5, 0.0), [1.0, 0.0, 0.0]);
        assert_eq!(poster.albedo(3.0, 0.0), [0.5; 3]);
    }

    #[test]
    fn noise_is_deterministic_and_bounded() {
        let t = Texture::Noisy { base: [0.5; 3], scale: 0.3, amount: 0.4, seed: 7 };
        for i in 0..100 {
            let (u, v) = (i as f32 * 0.37, i as f32 * -0.11);
            let c = t.albedo(u, v);
            assert_eq!(c, t.albedo(u, v));
            assert!(c.iter().all(|&x| (0.29..=0.71).contains(&x)), "{c:?}");
        }
    }
}
