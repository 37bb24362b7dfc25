//! Single-channel 32-bit float OpenEXR (channel `Y`): exact depth and
//! height. ZIP compression, scan lines in increasing order, written
//! sequentially so bytes do not depend on thread scheduling. Also RGB
//! images (channels `R`, `G`, `B`): environment maps.

use std::io::Cursor;
use std::path::Path;

use exr::prelude::{
    AnyChannel, AnyChannels, Blocks, Compression, Encoding, FlatSamples, Image, Layer, LayerAttributes, LineOrder,
    ReadChannels, ReadLayers, SmallVec, WritableImage, read,
};

use super::{IoError, read_file, write_atomic};

/// Encodes a `width` x `height` float image (row-major) as EXR bytes.
pub fn encode_y(width: u32, height: u32, values: &[f32]) -> Result<Vec<u8>, String> {
    if values.len() != width as usize * height as usize {
        return Err(format!("{} values for a {width}x{height} image", values.len()));
    }
    encode_channels(
        width,
        height,
        vec![AnyChannel::new("Y", FlatSamples::F32(values.to_vec()))],
    )
}

/// EXR bytes of float channels: ZIP, increasing scan lines, written
/// sequentially.
fn encode_channels(width: u32, height: u32, channels: Vec<AnyChannel<FlatSamples>>) -> Result<Vec<u8>, String> {
    let layer = Layer::new(
        (width as usize, height as usize),
        LayerAttributes::default(),
        Encoding {
            compression: Compression::ZIP16,
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        },
        AnyChannels::sort(SmallVec::from_vec(channels)),
    );
    let mut bytes = Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .non_parallel()
        .to_buffered(&mut bytes)
        .map_err(|e| e.to_string())?;
    Ok(bytes.into_inner())
}

/// Writes a float image atomically.
pub fn write_y(path: &Path, width: u32, height: u32, values: &[f32]) -> Result<(), IoError> {
    let bytes = encode_y(width, height, values).map_err(|e| IoError::new(path, e))?;
    write_atomic(path, &bytes)
}

/// Most pixels an EXR may claim (a 16385² height map is 268 M).
const MAX_PIXELS: u64 = 16385 * 16385;

/// Decodes EXR bytes into the first valid layer, all channels as flat
/// samples; refuses a header that claims an image larger than any viewmap
/// writes (a 16385² height map) before the decoder allocates for it.
fn decode_layer(bytes: &[u8]) -> Result<Layer<AnyChannels<FlatSamples>>, String> {
    let meta = exr::meta::MetaData::read_from_buffered(Cursor::new(bytes), false)
        .map_err(|e| format!("not a readable OpenEXR file: {e}"))?;
    for header in &meta.headers {
        let size = header.layer_size;
        let pixels = size.0 as u64 * size.1 as u64;
        if pixels > MAX_PIXELS {
            return Err(format!(
                "the file claims a {}x{} image, larger than {MAX_PIXELS} pixels",
                size.0, size.1
            ));
        }
    }
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| format!("not a readable OpenEXR file: {e}"))?;
    Ok(image.layer_data)
}

/// The samples of channel `name` as f32; `need` says what the reader needs
/// when it is missing.
fn channel_values(layer: &Layer<AnyChannels<FlatSamples>>, name: &str, need: &str) -> Result<Vec<f32>, String> {
    let list = &layer.channel_data.list;
    let channel = list.iter().find(|c| c.name == *name).ok_or_else(|| {
        let names: Vec<String> = list.iter().map(|c| c.name.to_string()).collect();
        format!("no channel named {name} (channels: {names:?}){need}")
    })?;
    Ok(channel.sample_data.values_as_f32().collect())
}

/// Decodes EXR bytes: (width, height, values of channel `Y`).
pub fn decode_y(bytes: &[u8]) -> Result<(u32, u32, Vec<f32>), String> {
    let layer = decode_layer(bytes)?;
    let values = channel_values(&layer, "Y", "")?;
    Ok((layer.size.0 as u32, layer.size.1 as u32, values))
}

/// Reads a float image written by [`write_y`] (or any EXR with a `Y` channel).
pub fn read_y(path: &Path) -> Result<(u32, u32, Vec<f32>), IoError> {
    decode_y(&read_file(path)?).map_err(|e| IoError::new(path, e))
}

/// Encodes a `width` x `height` linear RGB image (row-major) as EXR bytes
/// with float channels R, G, B.
pub fn encode_rgb(width: u32, height: u32, values: &[[f32; 3]]) -> Result<Vec<u8>, String> {
    if values.len() != width as usize * height as usize {
        return Err(format!("{} values for a {width}x{height} image", values.len()));
    }
    let channels = ["R", "G", "B"]
        .iter()
        .enumerate()
        .map(|(c, name)| AnyChannel::new(*name, FlatSamples::F32(values.iter().map(|v| v[c]).collect())))
        .collect();
    encode_channels(width, height, channels)
}

/// Writes an RGB float image atomically.
pub fn write_rgb(path: &Path, width: u32, height: u32, values: &[[f32; 3]]) -> Result<(), IoError> {
    let bytes = encode_rgb(width, height, values).map_err(|e| IoError::new(path, e))?;
    write_atomic(path, &bytes)
}

/// Reads an RGB OpenEXR image (channels R, G, B; any sample type):
/// (width, height, row-major linear RGB).
pub fn read_rgb(path: &Path) -> Result<(u32, u32, Vec<[f32; 3]>), IoError> {
    let decode = |bytes: &[u8]| {
        let layer = decode_layer(bytes)?;
        let need = "; an RGB image is needed";
        let (r, g, b) = (
            channel_values(&layer, "R", need)?,
            channel_values(&layer, "G", need)?,
            channel_values(&layer, "B", need)?,
        );
        let values = r.iter().zip(&g).zip(&b).map(|((r, g), b)| [*r, *g, *b]).collect();
        Ok::<_, String>((layer.size.0 as u32, layer.size.1 as u32, values))
    };
    decode(&read_file(path)?).map_err(|e| IoError::new(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_bits_and_nan() {
        let values: Vec<f32> = (0..12 * 7)
            .map(|i| if i % 5 == 0 { f32::NAN } else { i as f32 * 0.123 })
            .collect();
        let bytes = encode_y(12, 7, &values).unwrap();
        assert_eq!(bytes, encode_y(12, 7, &values).unwrap(), "deterministic bytes");
        let (w, h, back) = decode_y(&bytes).unwrap();
        assert_eq!((w, h), (12, 7));
        for (a, b) in values.iter().zip(&back) {
            assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
        }
        assert!(encode_y(3, 3, &values).is_err());
        assert!(decode_y(b"not an exr").is_err());
    }
}
