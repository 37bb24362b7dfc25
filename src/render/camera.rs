//! Camera models: the perspective pinhole camera of views and the
//! orthographic top-down camera of height maps, as ray generators.

use glam::{Mat3A, Vec3A};

use crate::geometry::{Grid, Intrinsics, Pose};

/// A pinhole camera. Ray directions have camera-frame z = 1, so the ray
/// parameter of a hit is its z-depth.
#[derive(Clone, Copy, Debug)]
pub struct PerspectiveCamera {
    /// Camera centre (world).
    pub origin: Vec3A,
    /// Camera-to-world rotation.
    pub rotation: Mat3A,
    /// Focal length x (pixels).
    pub fx: f32,
    /// Focal length y (pixels).
    pub fy: f32,
    /// Principal point x (pixels).
    pub cx: f32,
    /// Principal point y (pixels).
    pub cy: f32,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
}

impl PerspectiveCamera {
    /// The camera of intrinsics `k` at `pose`.
    pub fn new(k: &Intrinsics, pose: &Pose) -> PerspectiveCamera {
        PerspectiveCamera {
            origin: pose.translation.as_vec3a(),
            rotation: Mat3A::from(pose.rotation.as_mat3()),
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            width: k.width,
            height: k.height,
        }
    }

    /// World direction of the ray through pixel coordinates (u, v); integer
    /// coordinates are pixel centres.
    #[inline(always)]
    pub fn direction(&self, u: f32, v: f32) -> Vec3A {
        self.rotation * Vec3A::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// [`PerspectiveCamera::direction`] of eight pixels at once, per axis:
    /// the same bits (glam's matrix product is `(x_axis * x + y_axis * y) +
    /// z_axis * z`, here with z = 1). `AVX`: in 256-bit operations (the
    /// caller is compiled for AVX2).
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    pub unsafe fn directions<const AVX: bool>(&self, u: &[f32; 8], v: &[f32; 8]) -> [[f32; 8]; 3] {
        #[cfg(target_arch = "x86_64")]
        if AVX {
            // SAFETY: the caller guarantees AVX.
            return unsafe { self.directions_avx(u, v) };
        }
        let r = &self.rotation;
        let mut d = [[0.0; 8]; 3];
        for i in 0..8 {
            let (x, y) = ((u[i] - self.cx) / self.fx, (v[i] - self.cy) / self.fy);
            for a in 0..3 {
                d[a][i] = (r.x_axis[a] * x + r.y_axis[a] * y) + r.z_axis[a] * 1.0;
            }
        }
        d
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    unsafe fn directions_avx(&self, u: &[f32; 8], v: &[f32; 8]) -> [[f32; 8]; 3] {
        use std::arch::x86_64::*;
        let mut d = [[0.0; 8]; 3];
        // SAFETY: the caller guarantees AVX; every pointer is to eight floats.
        unsafe {
            let x = _mm256_div_ps(
                _mm256_sub_ps(_mm256_loadu_ps(u.as_ptr()), _mm256_set1_ps(self.cx)),
                _mm256_set1_ps(self.fx),
            );
            let y = _mm256_div_ps(
                _mm256_sub_ps(_mm256_loadu_ps(v.as_ptr()), _mm256_set1_ps(self.cy)),
                _mm256_set1_ps(self.fy),
            );
            let r = &self.rotation;
            for a in 0..3 {
                let xy = _mm256_add_ps(
                    _mm256_mul_ps(_mm256_set1_ps(r.x_axis[a]), x),
                    _mm256_mul_ps(_mm256_set1_ps(r.y_axis[a]), y),
                );
                let z = _mm256_mul_ps(_mm256_set1_ps(r.z_axis[a]), _mm256_set1_ps(1.0));
                _mm256_storeu_ps(d[a].as_mut_ptr(), _mm256_add_ps(xy, z));
            }
        }
        d
    }
}

/// A top-down orthographic camera over a height-map grid: rays start at
/// `z_top` above each vertex and travel straight down.
#[derive(Clone, Copy, Debug)]
pub struct OrthoCamera {
    /// The vertex grid rays start from.
    pub grid: Grid,
    /// Height rays start from (above every object).
    pub z_top: f32,
}

impl OrthoCamera {
    /// Every ray points straight down.
    pub const DIRECTION: Vec3A = Vec3A::new(0.0, 0.0, -1.0);

    /// Origin of the ray at fractional grid coordinates (row, col).
    #[inline(always)]
    pub fn origin(&self, row: f64, col: f64) -> Vec3A {
        Vec3A::new(
            (self.grid.x_min + col * self.grid.cell) as f32,
            (self.grid.y_max - row * self.grid.cell) as f32,
            self.z_top,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;

    /// The lane forms give `direction`'s bits, for tilted cameras and
    /// jittered, negative and far-off pixel coordinates.
    #[test]
    fn directions_have_the_bits_of_one_pixel_at_a_time() {
        let mut rng = Rng::new(17);
        for _ in 0..200 {
            let k = Intrinsics::from_fov(320, 240, 40.0 + 40.0 * rng.unit(), 30.0 + 30.0 * rng.unit());
            let angles = glam::DVec3::new(rng.unit() * 6.0, rng.unit() * 6.0, rng.unit() * 6.0);
            let pose = Pose {
                rotation: glam::DMat3::from_euler(glam::EulerRot::XYZ, angles.x, angles.y, angles.z),
                translation: glam::DVec3::new(rng.unit(), rng.unit(), rng.unit()),
            };
            let cam = PerspectiveCamera::new(&k, &pose);
            let u: [f32; 8] = std::array::from_fn(|_| (rng.unit() * 400.0 - 40.0) as f32);
            let v: [f32; 8] = std::array::from_fn(|_| (rng.unit() * 300.0 - 30.0) as f32);
            // SAFETY: without AVX.
            let mut forms = vec![unsafe { cam.directions::<false>(&u, &v) }];
            #[cfg(target_arch = "x86_64")]
            if is_x86_feature_detected!("avx") {
                // SAFETY: the CPU has AVX.
                forms.push(unsafe { cam.directions::<true>(&u, &v) });
            }
            for lanes in forms {
                for i in 0..8 {
                    let d = cam.direction(u[i], v[i]);
                    for a in 0..3 {
                        assert_eq!(
                            lanes[a][i].to_bits(),
                            d[a].to_bits(),
                            "pixel ({}, {}) axis {a}",
                            u[i],
                            v[i]
                        );
                    }
                }
            }
        }
    }
}
