//! NumPy `.npy` arrays of float32 (class probabilities, shape (C, H, W)).

use std::path::Path;

use npyz::WriterBuilder;

use super::{IoError, read_file, write_atomic};

/// Encodes a C-order float32 array of the given shape.
pub fn encode_f32(shape: &[u64], data: &[f32]) -> Result<Vec<u8>, String> {
    let n: u64 = shape.iter().product();
    if n != data.len() as u64 {
        return Err(format!("{} values for shape {shape:?}", data.len()));
    }
    let mut out = Vec::with_capacity(data.len() * 4 + 128);
    let mut writer = npyz::WriteOptions::new()
        .default_dtype()
        .shape(shape)
        .writer(&mut out)
        .begin_nd()
        .map_err(|e| e.to_string())?;
    writer.extend(data.iter().copied()).map_err(|e| e.to_string())?;
    writer.finish().map_err(|e| e.to_string())?;
    Ok(out)
}

/// Writes a float32 array atomically.
pub fn write_f32(path: &Path, shape: &[u64], data: &[f32]) -> Result<(), IoError> {
    write_atomic(path, &encode_f32(shape, data).map_err(|e| IoError::new(path, e))?)
}

/// Reads a float32 array: (shape, values in C order).
pub fn read_f32(path: &Path) -> Result<(Vec<u64>, Vec<f32>), IoError> {
    let bytes = read_file(path)?;
    let npy =
        npyz::NpyFile::new(&bytes[..]).map_err(|e| IoError::new(path, format!("not a readable .npy file: {e}")))?;
    let shape = npy.shape().to_vec();
    // A header may claim more values than the file holds: refuse it before
    // anything is allocated for them.
    let claimed = shape.iter().try_fold(1u64, |n, &d| n.checked_mul(d));
    if claimed
        .and_then(|n| n.checked_mul(4))
        .is_none_or(|b| b > bytes.len() as u64)
    {
        return Err(IoError::new(
            path,
            format!(
                "shape {shape:?} claims more float32 values than the file's {} bytes hold",
                bytes.len()
            ),
        ));
    }
    if npy.order() != npyz::Order::C {
        return Err(IoError::new(path, "Fortran-ordered arrays are not supported"));
    }
    let data: Vec<f32> = npy
        .into_vec::<f32>()
        .map_err(|e| IoError::new(path, format!("expected float32 values: {e}")))?;
    Ok((shape, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.npy");
        let data: Vec<f32> = (0..24)
            .map(|i| if i == 5 { f32::NAN } else { i as f32 / 7.0 })
            .collect();
        write_f32(&p, &[4, 2, 3], &data).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert!(bytes.starts_with(b"\x93NUMPY"));
        let header = String::from_utf8_lossy(&bytes[..128]);
        assert!(
            header.contains("'descr': '<f4'") && header.contains("'shape': (4, 2, 3"),
            "{header}"
        );
        let (shape, back) = read_f32(&p).unwrap();
        assert_eq!(shape, vec![4, 2, 3]);
        assert!(back[5].is_nan());
        assert_eq!(back[7], data[7]);
        assert!(write_f32(&p, &[5], &data).is_err());
    }
}
