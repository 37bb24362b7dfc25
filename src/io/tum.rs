//! TUM RGB-D trajectory files: `timestamp tx ty tz qx qy qz qw` per line,
//! camera-to-world, timestamps = frame index / fps.

use std::fmt::Write as _;
use std::path::Path;

use glam::{DQuat, DVec3};

use super::{IoError, read_file, write_atomic};
use crate::geometry::Pose;

/// Formats poses as a TUM trajectory (timestamps index / fps).
pub fn format(poses: &[Pose], fps: f64) -> String {
    let mut out = String::from("# timestamp tx ty tz qx qy qz qw (T_world_camera)\n");
    for (i, p) in poses.iter().enumerate() {
        let q = p.quaternion();
        // Sign-normalised so that equal rotations give equal text.
        let q = if q.w < 0.0 { -q } else { q };
        let t = p.translation;
        let _ = writeln!(
            out,
            "{:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
            i as f64 / fps,
            t.x,
            t.y,
            t.z,
            q.x,
            q.y,
            q.z,
            q.w
        );
    }
    out
}

/// Writes `poses` as a TUM trajectory (timestamps index / fps), atomically.
pub fn write(path: &Path, poses: &[Pose], fps: f64) -> Result<(), IoError> {
    write_atomic(path, format(poses, fps).as_bytes())
}

/// Reads a TUM trajectory: (timestamp, pose) per non-comment line.
pub fn read(path: &Path) -> Result<Vec<(f64, Pose)>, IoError> {
    let text = String::from_utf8(read_file(path)?).map_err(|_| IoError::new(path, "not UTF-8 text"))?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        match v {
            Ok(v) if v.len() == 8 && v.iter().all(|x| x.is_finite()) => {
                let q = DQuat::from_xyzw(v[4], v[5], v[6], v[7]);
                if (q.length() - 1.0).abs() > 1e-3 {
                    return Err(IoError::new(
                        path,
                        format!("line {}: quaternion is not unit length", n + 1),
                    ));
                }
                out.push((v[0], Pose::from_quaternion(q, DVec3::new(v[1], v[2], v[3]))));
            }
            _ => return Err(IoError::new(path, format!("line {}: expected 8 numbers", n + 1))),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::dvec3;

    #[test]
    fn tum_round_trip() {
        let poses = vec![
            Pose::from_forward_right(dvec3(0.1, 0.2, 0.3), dvec3(0.0, 0.3, -1.0), dvec3(1.0, 0.0, 0.0)),
            Pose::from_forward_right(dvec3(-0.1, 0.0, 0.25), dvec3(0.2, 0.0, -1.0), dvec3(0.0, -1.0, 0.0)),
        ];
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.tum");
        write(&p, &poses, 30.0).unwrap();
        let back = read(&p).unwrap();
        assert_eq!(back.len(), 2);
        assert!((back[1].0 - 1.0 / 30.0).abs() < 1e-6);
        for ((_, b), a) in back.iter().zip(&poses) {
            assert!(b.max_abs_diff(a) < 1e-8);
        }
        std::fs::write(&p, "0 1 2\n").unwrap();
        assert!(read(&p).unwrap_err().to_string().contains("line 1"));
    }
}
