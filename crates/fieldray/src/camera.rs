//! Pinhole and orthographic cameras built from eye / target / up.
//! Right-handed world; image row 0 is the top.

use crate::geometry::{Ray, V3};
use crate::{ensure_value, Result};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Projection {
    /// Vertical field of view in degrees.
    Perspective { fov_deg: f32 },
    /// Height of the view in world units.
    Orthographic { height: f32 },
}

#[derive(Debug, Clone, Copy)]
pub struct Camera {
    pub eye: V3,
    /// Unit view direction.
    pub forward: V3,
    /// Unit image-plane axes.
    pub right: V3,
    pub up: V3,
    pub projection: Projection,
    /// Half the image plane's height at unit distance (perspective) or in
    /// world units (orthographic): computed once, not per ray.
    half_height: f32,
}

impl Camera {
    pub fn new(
        eye: [f32; 3],
        target: [f32; 3],
        up: [f32; 3],
        projection: Projection,
    ) -> Result<Self> {
        let (eye, target, up) = (
            V3::from_array(eye),
            V3::from_array(target),
            V3::from_array(up),
        );
        // Named as the Python `Camera` names them.
        for (arg, v) in [("eye", eye), ("target", target), ("up", up)] {
            ensure_value!(
                v.is_finite(),
                arg,
                "three finite numbers",
                format!("{:?}", v.to_array())
            );
        }
        let f = target - eye;
        ensure_value!(
            f.length() > 0.0,
            "target",
            "a point different from eye",
            format!("{:?}", target.to_array())
        );
        let forward = f.normalized();
        let r = forward.cross(up);
        ensure_value!(
            r.length() > 1e-6 * up.length().max(1e-30),
            "up",
            "a vector not parallel to the view direction",
            format!("{:?}", up.to_array())
        );
        match projection {
            Projection::Perspective { fov_deg } => ensure_value!(
                fov_deg.is_finite() && fov_deg > 0.0 && fov_deg < 180.0,
                "fov",
                "degrees in (0, 180)",
                fov_deg
            ),
            Projection::Orthographic { height } => ensure_value!(
                height.is_finite() && height > 0.0,
                "ortho_height",
                "a positive world height",
                height
            ),
        }
        let right = r.normalized();
        let half_height = match projection {
            Projection::Perspective { fov_deg } => (0.5 * fov_deg.to_radians()).tan(),
            Projection::Orthographic { height } => 0.5 * height,
        };
        Ok(Self {
            eye,
            forward,
            right,
            up: right.cross(forward),
            projection,
            half_height,
        })
    }

    /// Half the image plane's height at unit distance (perspective:
    /// `tan(fov / 2)`) or in world units (orthographic).
    pub fn half_height(&self) -> f32 {
        self.half_height
    }

    /// The ray through continuous pixel position `(px, py)` of a `w × h`
    /// image (pixel centres at `+0.5`). Directions are unit length.
    #[inline]
    pub fn ray(&self, px: f32, py: f32, w: usize, h: usize) -> Ray {
        let aspect = w as f32 / h as f32;
        let sx = 2.0 * px / w as f32 - 1.0;
        let sy = 1.0 - 2.0 * py / h as f32;
        match self.projection {
            Projection::Perspective { .. } => {
                let t = self.half_height;
                let d = self.forward + self.right * (sx * t * aspect) + self.up * (sy * t);
                Ray {
                    origin: self.eye,
                    dir: d.normalized(),
                }
            }
            Projection::Orthographic { .. } => {
                let half = self.half_height;
                Ray {
                    origin: self.eye + self.right * (sx * half * aspect) + self.up * (sy * half),
                    dir: self.forward,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_ray_looks_at_target_and_corners_span_the_fov() {
        let c = Camera::new(
            [0.0, -5.0, 0.0],
            [0.0; 3],
            [0.0, 0.0, 1.0],
            Projection::Perspective { fov_deg: 90.0 },
        )
        .unwrap();
        let r = c.ray(50.0, 50.0, 100, 100);
        assert!((r.dir.y - 1.0).abs() < 1e-6);
        // Top edge centre at 45 degrees up; row 0 is the top.
        let top = c.ray(50.0, 0.0, 100, 100);
        assert!((top.dir.z - 0.5f32.sqrt()).abs() < 1e-5, "{:?}", top.dir);
        // Right-handed: +x is to the right when looking along +y with z up.
        let right = c.ray(100.0, 50.0, 100, 100);
        assert!(right.dir.x > 0.7);
    }

    #[test]
    fn orthographic_rays_are_parallel() {
        let c = Camera::new(
            [0.0, 0.0, 10.0],
            [0.0; 3],
            [0.0, 1.0, 0.0],
            Projection::Orthographic { height: 4.0 },
        )
        .unwrap();
        let a = c.ray(0.0, 0.0, 20, 10);
        let b = c.ray(20.0, 10.0, 20, 10);
        assert_eq!(a.dir.to_array(), b.dir.to_array());
        assert!((a.origin.y - 2.0).abs() < 1e-6);
        assert!((b.origin.x - 4.0).abs() < 1e-6);
    }

    #[test]
    fn degenerate_cameras_are_errors() {
        let p = Projection::Perspective { fov_deg: 30.0 };
        let arg = |eye, target, up, p| Camera::new(eye, target, up, p).unwrap_err().arg();
        let (z5, o, z) = ([0.0, 0.0, 5.0], [0.0; 3], [0.0, 0.0, 1.0]);
        assert_eq!(arg([0.0, f32::NAN, 5.0], o, z, p), Some("eye"));
        assert_eq!(arg(z5, [f32::INFINITY, 0.0, 0.0], z, p), Some("target"));
        assert_eq!(arg(z5, o, [0.0, f32::NAN, 1.0], p), Some("up"));
        assert_eq!(arg(o, o, z, p), Some("target"));
        assert_eq!(arg(z5, o, z, p), Some("up"));
        assert_eq!(arg(z5, o, [0.0, 0.0, -3.0], p), Some("up"));
        let y = [0.0, 1.0, 0.0];
        for fov_deg in [0.0, 180.0, 190.0, f32::NAN] {
            let p = Projection::Perspective { fov_deg };
            assert_eq!(arg(z5, o, y, p), Some("fov"), "{fov_deg}");
        }
        for height in [0.0, -1.0, f32::INFINITY] {
            let p = Projection::Orthographic { height };
            assert_eq!(arg(z5, o, y, p), Some("ortho_height"), "{height}");
        }
        // The valid neighbours of those cases are accepted.
        assert!(Camera::new(z5, o, y, p).is_ok());
        assert!(Camera::new(z5, o, y, Projection::Orthographic { height: 1.0 }).is_ok());
    }
}
