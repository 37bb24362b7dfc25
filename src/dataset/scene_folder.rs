//! The scene folder layout shared by `viewmap render`, `viewmap generate`
//! and `viewmap fuse`:
//!
//! ```text
//! scene.json  cameras.json  trajectory.tum  scene.ply  overview.png
//! heightmap/{rgb.png, height.exr, height.png, labels.png, instances.png, meta.json, preview.png}
//! views/NNNNNN_{rgb.png, depth.exr, depth.png, labels.png, instances.png, preview.png}
//! ```
//!
//! `NNNNNN_depth.*` is always the exact z-depth. Under a depth sensor model
//! (`render.depth_sensor`) the measurement is written beside it as
//! `NNNNNN_depth_sensor.{exr,png}`, and reading the view back gives it as
//! `Frame::depth` (what a camera delivers) with the exact one as
//! `Frame::ideal_depth`.

use std::path::Path;

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::classes::{ClassEntry, class_table_with_no_label};
use crate::colour::encode_rgb;
use crate::geometry::{Grid, Intrinsics, Pose};
use crate::io::ply::PlyVertex;
use crate::io::{IoError, exr, json, ply, png, preview, tum, write_atomic};
use crate::render::{Frame, HeightMapImage, World, texture};

/// Version of cameras.json and meta.json.
pub const FORMAT_VERSION: u32 = 1;

/// One camera of cameras.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraEntry {
    /// The view's index.
    pub index: u32,
    /// File-name stem of the view's images (zero-padded index).
    pub name: String,
    /// Seconds: index / fps.
    pub timestamp: f64,
    /// Camera-to-world, 4x4 row-major.
    #[serde(rename = "T_world_camera")]
    pub t_world_camera: [[f64; 4]; 4],
}

/// cameras.json: intrinsics and one pose per view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CamerasFile {
    /// Version of cameras.json.
    pub format_version: u32,
    /// Always "z": depth images hold z-depth along the optical axis (metres).
    pub depth: String,
    /// Frame rate of the timestamps.
    pub fps: f64,
    /// The pinhole camera.
    pub intrinsics: Intrinsics,
    /// One entry per view.
    pub frames: Vec<CameraEntry>,
}

impl CamerasFile {
    /// The file for `poses` seen through `intrinsics`.
    pub fn new(intrinsics: Intrinsics, poses: &[Pose], fps: f64) -> CamerasFile {
        CamerasFile {
            format_version: FORMAT_VERSION,
            depth: "z".into(),
            fps,
            intrinsics,
            frames: poses
                .iter()
                .enumerate()
                .map(|(i, p)| CameraEntry {
                    index: i as u32,
                    name: view_stem(i),
                    timestamp: i as f64 / fps,
                    t_world_camera: p.to_rows(),
                })
                .collect(),
        }
    }

    /// Reads cameras.json and checks every pose.
    pub fn read(path: &Path) -> Result<CamerasFile, IoError> {
        let file: CamerasFile = json::read(path)?;
        if file.format_version != FORMAT_VERSION {
            return Err(IoError::new(
                path,
                format!("format_version {} is not supported", file.format_version),
            ));
        }
        for f in &file.frames {
            Pose::from_rows(&f.t_world_camera).map_err(|e| IoError::new(path, format!("frame {}: {e}", f.index)))?;
        }
        Ok(file)
    }

    /// The views' poses, in order.
    pub fn poses(&self) -> Vec<Pose> {
        self.frames
            .iter()
            .map(|f| Pose::from_rows(&f.t_world_camera).expect("checked on read"))
            .collect()
    }
}

/// heightmap/meta.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeightMapMeta {
    /// Version of meta.json.
    pub format_version: u32,
    /// Vertex rows.
    pub rows: u32,
    /// Vertex columns.
    pub cols: u32,
    /// Vertex spacing (metres).
    pub cell: f64,
    /// World x of column 0 (metres).
    pub x_min: f64,
    /// World y of row 0 (metres).
    pub y_max: f64,
    /// World x of the last column.
    pub x_max: f64,
    /// World y of the last row.
    pub y_min: f64,
    /// "rendered" (ground truth) or "fused".
    pub source: String,
    /// height.png value = round(height_m * height_png_per_m).
    pub height_png_per_m: f64,
    /// height.png value of invalid / unobserved vertices.
    pub height_png_invalid: u16,
    /// The class table, with 255 (no label: unobserved or outside the map).
    pub classes: Vec<ClassEntry>,
    /// "vertex": each value sits at a grid point (vertex-registered), not
    /// at the centre of a cell; absent in files from before it was written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub registration: Option<String>,
    /// Unit of x, y, cell and heights ("metre").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub units: Option<String>,
    /// The mapping in words: "x = x_min + col * cell, y = y_max - row * cell".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mapping: Option<String>,
    /// The same as an affine: world (x, y, 1) = `xy_from_row_col` · (row, col, 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xy_from_row_col: Option<[[f64; 3]; 3]>,
}

impl HeightMapMeta {
    /// The meta.json of a height map on `grid`.
    pub fn new(grid: &Grid, source: &str) -> HeightMapMeta {
        HeightMapMeta {
            format_version: FORMAT_VERSION,
            rows: grid.rows,
            cols: grid.cols,
            cell: grid.cell,
            x_min: grid.x_min,
            y_max: grid.y_max,
            x_max: grid.x_max(),
            y_min: grid.y_min(),
            source: source.to_string(),
            height_png_per_m: f64::from(png::HEIGHT_PNG_PER_M),
            height_png_invalid: png::HEIGHT_PNG_INVALID,
            classes: class_table_with_no_label(),
            registration: Some("vertex".to_string()),
            units: Some("metre".to_string()),
            mapping: Some("x = x_min + col * cell, y = y_max - row * cell".to_string()),
            xy_from_row_col: Some([
                [0.0, grid.cell, grid.x_min],
                [-grid.cell, 0.0, grid.y_max],
                [0.0, 0.0, 1.0],
            ]),
        }
    }

    /// The grid the file describes.
    pub fn grid(&self) -> Grid {
        Grid {
            rows: self.rows,
            cols: self.cols,
            cell: self.cell,
            x_min: self.x_min,
            y_max: self.y_max,
        }
    }
}

/// Zero-padded file-name stem of view `i`.
pub fn view_stem(i: usize) -> String {
    format!("{i:06}")
}

/// Writes the image files of one view into `views_dir`.
pub fn write_view(views_dir: &Path, index: usize, frame: &Frame, previews: bool) -> Result<(), IoError> {
    let (w, h) = (frame.width(), frame.height());
    let stem = view_stem(index);
    let p = |suffix: &str| views_dir.join(format!("{stem}_{suffix}"));
    png::write_rgb8(&p("rgb.png"), w, h, &frame.rgb)?;
    let exact = frame.exact_depth();
    exr::write_y(&p("depth.exr"), w, h, exact)?;
    let depth_mm: Vec<u16> = exact.iter().map(|&d| png::depth_to_png(d)).collect();
    png::write_gray16(&p("depth.png"), w, h, &depth_mm)?;
    if frame.ideal_depth.is_some() {
        exr::write_y(&p("depth_sensor.exr"), w, h, &frame.depth)?;
        let sensor_mm: Vec<u16> = frame.depth.iter().map(|&d| png::depth_to_png(d)).collect();
        png::write_gray16(&p("depth_sensor.png"), w, h, &sensor_mm)?;
    }
    png::write_gray8(&p("labels.png"), w, h, &frame.labels)?;
    png::write_gray16(&p("instances.png"), w, h, &frame.instances)?;
    if previews {
        write_atomic(&p("preview.png"), &preview::encode(&view_preview(frame)))?;
    }
    Ok(())
}

/// RGB | depth | labels side by side.
pub fn view_preview(frame: &Frame) -> image::RgbImage {
    let (w, h) = (frame.width(), frame.height());
    let (lo, hi) = preview::finite_range(&frame.depth).unwrap_or((0.0, 1.0));
    let tiles = [
        preview::to_image(w, h, &frame.rgb),
        preview::to_image(w, h, &preview::colorize(&frame.depth, lo, hi)),
        preview::to_image(w, h, &preview::label_overlay(&frame.rgb, &frame.labels)),
    ];
    preview::sheet(&tiles, 3, w, h)
}

/// Height preview: turbo from the table (0) to the tallest point (>= 1 cm).
pub fn height_preview(map: &HeightMapImage) -> Vec<[u8; 3]> {
    let hi = preview::finite_range(&map.height).map_or(0.01, |r| r.1.max(0.01));
    preview::colorize(&map.height, 0.0, hi)
}

/// Writes a height map's files into `dir` (which must exist).
pub fn write_heightmap(dir: &Path, map: &HeightMapImage, source: &str, previews: bool) -> Result<(), IoError> {
    let (w, h) = (map.grid.cols, map.grid.rows);
    png::write_rgb8(&dir.join("rgb.png"), w, h, &map.rgb)?;
    exr::write_y(&dir.join("height.exr"), w, h, &map.height)?;
    let h_png: Vec<u16> = map.height.iter().map(|&v| png::height_to_png(v)).collect();
    png::write_gray16(&dir.join("height.png"), w, h, &h_png)?;
    png::write_gray8(&dir.join("labels.png"), w, h, &map.labels)?;
    png::write_gray16(&dir.join("instances.png"), w, h, &map.instances)?;
    json::write(&dir.join("meta.json"), &HeightMapMeta::new(&map.grid, source))?;
    if previews {
        let tiles = [
            preview::to_image(w, h, &map.rgb),
            preview::to_image(w, h, &height_preview(map)),
            preview::to_image(w, h, &preview::label_overlay(&map.rgb, &map.labels)),
        ];
        write_atomic(
            &dir.join("preview.png"),
            &preview::encode(&preview::sheet(&tiles, 3, w.min(512), h.min(512))),
        )?;
    }
    Ok(())
}

/// Reads a height map written by [`write_heightmap`].
pub fn read_heightmap(dir: &Path) -> Result<(HeightMapMeta, HeightMapImage), IoError> {
    let meta_path = dir.join("meta.json");
    let meta: HeightMapMeta = json::read(&meta_path)?;
    if meta.format_version != FORMAT_VERSION {
        return Err(IoError::new(
            &meta_path,
            format!("format_version {} is not supported", meta.format_version),
        ));
    }
    let grid = meta.grid();
    let expect = |path: &Path, w: u32, h: u32| {
        if (w, h) == (grid.cols, grid.rows) {
            Ok(())
        } else {
            Err(IoError::new(
                path,
                format!("image is {w}x{h}, meta.json says {}x{}", grid.cols, grid.rows),
            ))
        }
    };
    let p = dir.join("height.exr");
    let (w, h, height) = exr::read_y(&p)?;
    expect(&p, w, h)?;
    let p = dir.join("rgb.png");
    let (w, h, rgb) = png::read_rgb8(&p)?;
    expect(&p, w, h)?;
    let p = dir.join("labels.png");
    let (w, h, labels) = png::read_gray8(&p)?;
    expect(&p, w, h)?;
    let p = dir.join("instances.png");
    let instances = if p.exists() {
        let (w, h, v) = png::read_gray16(&p)?;
        expect(&p, w, h)?;
        v
    } else {
        vec![0; grid.len()]
    };
    Ok((
        meta,
        HeightMapImage {
            grid,
            rgb,
            height,
            labels,
            instances,
        },
    ))
}

/// Reads view `index` of a folder (images must match the intrinsics).
pub fn read_view(views_dir: &Path, index: usize, intrinsics: &Intrinsics, pose: Pose) -> Result<Frame, IoError> {
    let stem = view_stem(index);
    let p = |suffix: &str| views_dir.join(format!("{stem}_{suffix}"));
    let expect = |path: &Path, w: u32, h: u32| {
        if (w, h) == (intrinsics.width, intrinsics.height) {
            Ok(())
        } else {
            Err(IoError::new(
                path,
                format!(
                    "image is {w}x{h}, cameras.json says {}x{}",
                    intrinsics.width, intrinsics.height
                ),
            ))
        }
    };
    let path = p("depth.exr");
    let (w, h, exact) = exr::read_y(&path)?;
    expect(&path, w, h)?;
    let path = p("depth_sensor.exr");
    let (depth, ideal_depth) = if path.exists() {
        let (w, h, sensor) = exr::read_y(&path)?;
        expect(&path, w, h)?;
        (sensor, Some(exact))
    } else {
        (exact, None)
    };
    let path = p("rgb.png");
    let (w, h, rgb) = png::read_rgb8(&path)?;
    expect(&path, w, h)?;
    let path = p("labels.png");
    let (w, h, labels) = png::read_gray8(&path)?;
    expect(&path, w, h)?;
    let path = p("instances.png");
    let instances = if path.exists() {
        let (w, h, v) = png::read_gray16(&path)?;
        expect(&path, w, h)?;
        v
    } else {
        vec![0; intrinsics.pixel_count()]
    };
    Ok(Frame {
        intrinsics: *intrinsics,
        pose,
        rgb,
        depth,
        ideal_depth,
        labels,
        instances,
    })
}

/// Writes cameras.json and trajectory.tum for the views.
pub fn write_cameras(dir: &Path, intrinsics: Intrinsics, poses: &[Pose], fps: f64) -> Result<(), IoError> {
    json::write(&dir.join("cameras.json"), &CamerasFile::new(intrinsics, poses, fps))?;
    tum::write(&dir.join("trajectory.tum"), poses, fps)
}

/// Writes every triangle the tracer sees (objects and the table quad) as a
/// binary PLY with per-vertex sRGB albedo, class id and instance id.
pub fn write_scene_ply(path: &Path, world: &World) -> Result<(), IoError> {
    let mut vertices = Vec::with_capacity(world.triangle_count() * 3 + 4);
    let mut faces = Vec::with_capacity(world.triangle_count() + 2);
    let (c, s) = (world.table_center, world.table_half_size);
    let table_rgb = encode_rgb(Vec3::from(world.materials[0].mean_color()));
    for (x, y) in [(-s, -s), (s, -s), (s, s), (-s, s)] {
        vertices.push(PlyVertex {
            position: [c.x + x, c.y + y, 0.0],
            rgb: table_rgb,
            class_id: 0,
            instance_id: 0,
        });
    }
    faces.extend([[0, 1, 2], [0, 2, 3]]);
    for (tri, info) in world.positions.iter().zip(&world.info) {
        let object = &world.objects[info.object as usize];
        let material = &world.materials[info.material as usize];
        let base = vertices.len() as u32;
        for p in tri {
            let local: Vec3 = object.world_to_local.transform_point3a(*p).into();
            vertices.push(PlyVertex {
                position: [p.x, p.y, p.z],
                rgb: encode_rgb(texture::albedo(&material.albedo, local)),
                class_id: object.class_id,
                instance_id: object.instance_id,
            });
        }
        faces.push([base, base + 1, base + 2]);
    }
    ply::write(
        path,
        &vertices,
        &faces,
        "viewmap scene: every triangle the tracer sees, three vertices each, albedo colour",
        ply::Instances::Written,
    )
}

/// The overview sheet: height map RGB | height | labels, then each view's
/// RGB | depth | labels (at most `max_views`).
pub fn overview(map: &HeightMapImage, views: &[Frame], max_views: usize) -> image::RgbImage {
    let (w, h) = (map.grid.cols, map.grid.rows);
    let top = preview::sheet(
        &[
            preview::to_image(w, h, &map.rgb),
            preview::to_image(w, h, &height_preview(map)),
            preview::to_image(w, h, &preview::label_overlay(&map.rgb, &map.labels)),
        ],
        3,
        320,
        320,
    );
    let rows: Vec<image::RgbImage> = views.iter().take(max_views).map(view_preview).collect();
    let tile_h = 240;
    let mut out = image::RgbImage::from_pixel(960, 320 + tile_h * rows.len() as u32, image::Rgb([24, 24, 24]));
    image::imageops::replace(&mut out, &top, 0, 0);
    for (i, r) in rows.iter().enumerate() {
        let resized = image::imageops::resize(r, 960, tile_h, image::imageops::FilterType::Triangle);
        image::imageops::replace(&mut out, &resized, 0, 320 + i64::from(tile_h) * i as i64);
    }
    out
}
