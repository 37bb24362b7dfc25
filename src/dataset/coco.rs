//! COCO instance annotations of scene folders (what BlenderProc and Kubric
//! users feed to detectors): per image, one annotation per object instance
//! visible in it, with its category (our class table), an uncompressed RLE
//! mask, the bounding box and the area, all from the image's instances.png
//! and labels.png. Views and height-map crops get a file each.
//!
//! `file_name`s are relative to the annotations file. Masks are COCO's
//! uncompressed RLE: run lengths over the image in column-major order,
//! starting with a run of zeros (`pycocotools.mask.frPyObjects` reads it).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::classes::{CLASS_NAMES, NO_LABEL};
use crate::error::{Error, Result};
use crate::io::{IoError, json, png};

/// One image of a COCO file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoImage {
    /// The image's id (1-based, in file order).
    pub id: u64,
    /// Path of the RGB image relative to the annotations file.
    pub file_name: String,
    /// Width (pixels).
    pub width: u32,
    /// Height (pixels).
    pub height: u32,
}

/// A category: a row of the class table (surface, class 0, has no instances
/// and is left out).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    /// The class id.
    pub id: u8,
    /// The class name.
    pub name: String,
    /// COCO's super-category (here the name again).
    pub supercategory: String,
}

/// An uncompressed RLE mask.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoRle {
    /// Run lengths, column-major, starting with zeros.
    pub counts: Vec<u64>,
    /// [height, width].
    pub size: [u32; 2],
}

/// One instance in one image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoAnnotation {
    /// The annotation's id (1-based, in file order).
    pub id: u64,
    /// The image it belongs to.
    pub image_id: u64,
    /// The class of the instance.
    pub category_id: u8,
    /// The mask.
    pub segmentation: CocoRle,
    /// Pixels in the mask.
    pub area: u64,
    /// [x, y, width, height] of the mask's bounding box (pixels).
    pub bbox: [u32; 4],
    /// 0: a single object.
    pub iscrowd: u8,
    /// Our instance id in the scene (index + 1 of the object in scene.json).
    pub viewmap_instance: u16,
}

/// A COCO annotations file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoFile {
    /// What the file holds.
    pub info: CocoInfo,
    /// The images.
    pub images: Vec<CocoImage>,
    /// The categories.
    pub categories: Vec<CocoCategory>,
    /// The instances.
    pub annotations: Vec<CocoAnnotation>,
}

/// The file's `info` block.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoInfo {
    /// What the images are.
    pub description: String,
    /// The viewmap version that wrote it.
    pub version: String,
}

/// Which images of a scene folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CocoImages {
    /// The perspective views (views/NNNNNN_*).
    Views,
    /// The height-map crops (crops/NNNNNN_*).
    Crops,
}

impl CocoImages {
    fn folder(self) -> &'static str {
        match self {
            CocoImages::Views => "views",
            CocoImages::Crops => "crops",
        }
    }
}

/// The categories: classes 1.. of the class table.
pub fn categories() -> Vec<CocoCategory> {
    CLASS_NAMES
        .iter()
        .enumerate()
        .skip(1)
        .map(|(id, name)| CocoCategory {
            id: id as u8,
            name: (*name).to_string(),
            supercategory: (*name).to_string(),
        })
        .collect()
}

/// Column-major uncompressed RLE of `mask` (row-major, `w` x `h`).
pub fn rle(mask: &[bool], w: u32, h: u32) -> CocoRle {
    let (w, h) = (w as usize, h as usize);
    let mut counts = Vec::new();
    let (mut current, mut run) = (false, 0u64);
    for c in 0..w {
        for r in 0..h {
            let v = mask[r * w + c];
            if v != current {
                counts.push(run);
                current = v;
                run = 0;
            }
            run += 1;
        }
    }
    counts.push(run);
    CocoRle {
        counts,
        size: [h as u32, w as u32],
    }
}

/// The stems (NNNNNN) of a scene folder's images of `kind`, sorted.
fn stems(scene_dir: &Path, kind: CocoImages) -> Result<Vec<String>> {
    let dir = scene_dir.join(kind.folder());
    let mut stems: Vec<String> = std::fs::read_dir(&dir)
        .map_err(|e| IoError::new(&dir, e))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.file_name()
                .to_str()
                .and_then(|n| n.strip_suffix("_rgb.png"))
                .map(str::to_string)
        })
        .collect();
    stems.sort();
    Ok(stems)
}

/// Adds the images of `kind` of the scene folder `scene_dir` to `file`;
/// `prefix` is the folder's path relative to the annotations file.
pub fn add_scene(file: &mut CocoFile, scene_dir: &Path, prefix: &str, kind: CocoImages) -> Result<()> {
    for stem in stems(scene_dir, kind)? {
        let base = scene_dir.join(kind.folder());
        let instances_path = base.join(format!("{stem}_instances.png"));
        if !instances_path.exists() {
            return Err(Error::Usage(format!(
                "{}: missing; COCO export needs each image's instances (regenerate folders written before crops had them)",
                instances_path.display()
            )));
        }
        let (w, h, instances) = png::read_gray16(&instances_path)?;
        let (lw, lh, labels) = png::read_gray8(&base.join(format!("{stem}_labels.png")))?;
        if (lw, lh) != (w, h) {
            return Err(IoError::new(&instances_path, "size differs from the labels image").into());
        }
        let image_id = file.images.len() as u64 + 1;
        file.images.push(CocoImage {
            id: image_id,
            file_name: format!("{prefix}{}/{stem}_rgb.png", kind.folder()),
            width: w,
            height: h,
        });
        let mut ids: Vec<u16> = instances.iter().copied().filter(|&k| k != 0).collect();
        ids.sort_unstable();
        ids.dedup();
        for k in ids {
            let mask: Vec<bool> = instances.iter().map(|&v| v == k).collect();
            let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
            let mut area = 0u64;
            let mut class = NO_LABEL;
            for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
                let (x, y) = ((i % w as usize) as u32, (i / w as usize) as u32);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
                area += 1;
                if class == NO_LABEL {
                    class = labels[i];
                } else if labels[i] != class {
                    return Err(IoError::new(
                        &instances_path,
                        format!("instance {k} has pixels of classes {class} and {}", labels[i]),
                    )
                    .into());
                }
            }
            if class == 0 || usize::from(class) >= CLASS_NAMES.len() {
                return Err(IoError::new(&instances_path, format!("instance {k} has class {class}")).into());
            }
            file.annotations.push(CocoAnnotation {
                id: file.annotations.len() as u64 + 1,
                image_id,
                category_id: class,
                segmentation: rle(&mask, w, h),
                area,
                bbox: [x0, y0, x1 - x0 + 1, y1 - y0 + 1],
                iscrowd: 0,
                viewmap_instance: k,
            });
        }
    }
    Ok(())
}

/// An empty file of `kind` images.
pub fn new_file(kind: CocoImages, what: &str) -> CocoFile {
    CocoFile {
        info: CocoInfo {
            description: format!("viewmap {}: {what}", kind.folder()),
            version: env!("CARGO_PKG_VERSION").to_string(),
        },
        images: Vec::new(),
        categories: categories(),
        annotations: Vec::new(),
    }
}

/// The annotation files' names: `{stem}_views.json` and `{stem}_crops.json`.
pub fn file_names(stem: &str) -> [(CocoImages, String); 2] {
    [
        (CocoImages::Views, format!("{stem}_views.json")),
        (CocoImages::Crops, format!("{stem}_crops.json")),
    ]
}

/// Writes `coco_views.json` and `coco_crops.json` into a scene folder.
pub fn export_scene_folder(scene_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for (kind, name) in file_names("coco") {
        let mut file = new_file(kind, "one scene");
        add_scene(&mut file, scene_dir, "", kind)?;
        let path = scene_dir.join(name);
        json::write(&path, &file)?;
        written.push(path);
    }
    Ok(written)
}

/// Writes `coco_{split}_views.json` and `coco_{split}_crops.json` at the
/// dataset root over `scenes` (folder names relative to the root, e.g.
/// `train/000003`), in the order given.
pub fn export_split(root: &Path, split: &str, scenes: &[String]) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for (kind, name) in file_names(&format!("coco_{split}")) {
        let mut file = new_file(kind, &format!("the {split} split"));
        for scene in scenes {
            add_scene(&mut file, &root.join(scene), &format!("{scene}/"), kind)?;
        }
        let path = root.join(name);
        json::write(&path, &file)?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rle_is_column_major_and_starts_with_zeros() {
        // 3 wide, 2 high:  . x .
        //                  x x .
        let mask = [false, true, false, true, true, false];
        let r = rle(&mask, 3, 2);
        assert_eq!(r.size, [2, 3]);
        // Column-major: (0,0)=0 (1,0)=1 | (0,1)=1 (1,1)=1 | (0,2)=0 (1,2)=0
        assert_eq!(r.counts, vec![1, 3, 2]);
        let all = rle(&[true; 4], 2, 2);
        assert_eq!(all.counts, vec![0, 4]);
    }
}
