//! Pinhole camera shared by the visible imager, the TIR imager and the LRF (co-boresighted).

use nalgebra::{Vector2, Vector3};

/// Image width and height (pixels).
pub const IMG: usize = 128;

/// Number of pixels per image.
pub const NPIX: usize = IMG * IMG;

/// Full field of view (degrees).
pub const FOV_DEG: f64 = 30.0;

/// Pinhole intrinsics in the OpenCV convention (+z boresight, +x right, +y down).
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    /// Focal length in pixels: `64 / tan(15°)`.
    pub f: f64,
    /// Principal point x (pixels): the image centre; pixel `i` spans `[i, i+1)` with its centre at `i + 0.5`.
    pub cx: f64,
    /// Principal point y (pixels).
    pub cy: f64,
}

impl Default for Camera {
    fn default() -> Self {
        let half = (FOV_DEG / 2.0).to_radians();
        Camera {
            f: (IMG as f64 / 2.0) / half.tan(),
            cx: IMG as f64 / 2.0,
            cy: IMG as f64 / 2.0,
        }
    }
}

impl Camera {
    /// Unit ray direction (camera frame) through the centre of pixel (`col`, `row`).
    pub fn pixel_ray(&self, col: usize, row: usize) -> Vector3<f64> {
        let u = col as f64 + 0.5;
        let v = row as f64 + 0.5;
        Vector3::new((u - self.cx) / self.f, (v - self.cy) / self.f, 1.0).normalize()
    }

    /// Project a camera-frame point to pixel coordinates, `None` behind the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        (p.z > 1e-9)
            .then(|| Vector2::new(self.f * p.x / p.z + self.cx, self.f * p.y / p.z + self.cy))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fov_and_centre() {
        let c = Camera::default();
        assert!((c.f - 238.8512).abs() < 1e-3);
        // The image edge (u = 0) is 15° off-axis.
        let edge = Vector3::new(-c.cx / c.f, 0.0, 1.0).normalize();
        assert!((edge.z.acos().to_degrees() - 15.0).abs() < 1e-9);
        let p = c.project(&(c.pixel_ray(10, 100) * 7.0)).unwrap();
        assert!((p.x - 10.5).abs() < 1e-9 && (p.y - 100.5).abs() < 1e-9);
        assert!(c.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }
}
