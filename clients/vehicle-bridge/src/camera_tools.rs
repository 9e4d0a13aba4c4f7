//! The camera side of the command line: `vehicle-bridge detect`, `tag-sheet`,
//! `render-frame`, and loading the calibration / marker map files for
//! `vehicle-bridge --camera …`.

use crate::vision::detector::{
    min_side_px, view_fraction, ApparentSize, Detector, DetectorConfig, Family, TagDetection,
};
use crate::vision::lens::{Calibration, CameraModel};
use crate::vision::markers::{carrier_pose, fixes, Role, Scene, TagMap};
use crate::vision::render::{render, tag_sheet, Patch, RenderOptions};
use crate::vision::source::read_image;
use anyhow::Context;
use clap::Args;
use pursuit::wire::Observation;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Bad input to a tool (unreadable image, bad calibration, bad marker map): the binary
/// exits with status 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct InputError(pub String);

fn input_error(e: impl std::fmt::Display) -> anyhow::Error {
    InputError(e.to_string()).into()
}

/// The calibration shipped for `--sim --camera render` (a 1280×720 camera 3 m up).
pub const DEFAULT_CALIBRATION: &str = include_str!("../camera/overhead-720p.yaml");
/// The marker map shipped for `--sim --camera render`.
pub const DEFAULT_MARKERS: &str = include_str!("../camera/markers.yaml");

/// Reads a calibration file.
///
/// # Errors
/// [`InputError`] naming the file and the bad key.
pub fn load_calibration(path: &Path) -> anyhow::Result<Calibration> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| input_error(format!("camera config {}: {e}", path.display())))?;
    Calibration::parse(&text)
        .map_err(|e| input_error(format!("camera config {}: {e}", path.display())))
}

/// Reads a marker map file.
///
/// # Errors
/// [`InputError`] naming the file and the bad field.
pub fn load_markers(path: &Path) -> anyhow::Result<TagMap> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| input_error(format!("marker map {}: {e}", path.display())))?;
    TagMap::parse(&text).map_err(|e| input_error(format!("marker map {}: {e}", path.display())))
}

/// How well the quad search at `decimate` sees the markers of `map` through `model`
/// (the rule of `api/camera.md`: the apparent black square must be at least
/// [`min_side_px`] px): one line per family, size and height, naming the ids, the
/// apparent side at the centre and at worst, and the fraction of the view where they
/// are found at this decimation and at 1. The flag is `true` when that fraction is
/// under 90 %.
pub fn marker_size_report(
    model: &CameraModel,
    map: &TagMap,
    decimate: usize,
) -> Vec<(bool, String)> {
    let mut groups: Vec<(Family, f64, f64, Vec<u32>)> = Vec::new();
    for m in map.markers() {
        match groups
            .iter_mut()
            .find(|g| (g.0, g.1, g.2) == (m.family, m.size, m.height))
        {
            Some(g) => g.3.push(m.id),
            None => groups.push((m.family, m.size, m.height, vec![m.id])),
        }
    }
    let mut out = Vec::new();
    for (family, size, height, ids) in groups {
        let Some(seen) = ApparentSize::over_view(model, size, height) else {
            continue;
        };
        let need = min_side_px(family, decimate);
        let here = view_fraction(model, size, height, need);
        let full = view_fraction(model, size, height, min_side_px(family, 1));
        out.push((
            here < 0.9,
            format!(
                "{family} ids {ids:?} ({size} m at height {height} m) look {:.1} px at the \
                 image centre, {:.1} px at worst; decimation {decimate} finds tags from \
                 {need:.0} px: over {:.0} % of the view (decimation 1: {:.0} %)",
                seen.centre,
                seen.smallest,
                here * 100.0,
                full * 100.0
            ),
        ));
    }
    out
}

/// Flags of `vehicle-bridge detect`.
#[derive(Debug, Clone, Args)]
pub struct DetectArgs {
    /// The image (PNG or JPEG).
    #[arg(long, value_name = "FILE")]
    pub image: PathBuf,
    /// Calibration file (OpenCV / ROS camera_info YAML with a `mount` section).
    #[arg(long, value_name = "FILE")]
    pub camera_config: PathBuf,
    /// Marker map (YAML or JSON): adds roles and the sensed pursuer, target, obstacles.
    #[arg(long, value_name = "FILE")]
    pub markers: Option<PathBuf>,
    /// Tag families searched (default: the marker map's, else tag36h11).
    #[arg(long = "family", value_name = "FAMILY")]
    pub families: Vec<String>,
    /// Height of the plane of markers not in the map, m.
    #[arg(long, default_value_t = 0.0)]
    pub tag_height: f64,
    /// Quad search decimation (1 = full resolution).
    #[arg(long, default_value_t = 2)]
    pub decimate: usize,
}

#[derive(Debug, Serialize)]
struct PoseOut {
    x: f64,
    y: f64,
    theta: f64,
}

#[derive(Debug, Serialize)]
struct DetectionOut {
    #[serde(flatten)]
    detection: TagDetection,
    /// Ground-plane pose of the marker centre.
    pose: Option<PoseOut>,
    /// Side of the black square measured on its plane, m.
    side: Option<f64>,
    /// What the marker map says it is on.
    #[serde(skip_serializing_if = "Option::is_none")]
    role: Option<Role>,
    /// Used for the scene (registered, plausible size and shape).
    #[serde(skip_serializing_if = "Option::is_none")]
    accepted: Option<bool>,
}

/// Runs `detect`: prints the JSON report on stdout.
///
/// # Errors
/// [`InputError`] on an unreadable image, bad calibration or marker map, unknown
/// family, or an image whose size is not the calibration's.
pub fn detect(args: &DetectArgs) -> anyhow::Result<()> {
    let cal = load_calibration(&args.camera_config)?;
    let model = cal.model;
    let map = args.markers.as_deref().map(load_markers).transpose()?;
    let image = read_image(&args.image).map_err(|e| input_error(format!("{e:#}")))?;
    if (image.width, image.height) != (model.width, model.height) {
        return Err(input_error(format!(
            "{} is {}×{} but the calibration is for {}×{}",
            args.image.display(),
            image.width,
            image.height,
            model.width,
            model.height
        )));
    }
    if !args.tag_height.is_finite() {
        return Err(input_error("--tag-height must be finite"));
    }
    let families = if args.families.is_empty() {
        map.as_ref()
            .map_or(vec![Family::Tag36h11], |m| m.families())
    } else {
        args.families
            .iter()
            .map(|f| f.parse::<Family>())
            .collect::<Result<_, _>>()
            .map_err(input_error)?
    };
    let mut detector = Detector::new(DetectorConfig {
        families,
        decimate: args.decimate,
        ..DetectorConfig::default()
    })
    .map_err(|e| input_error(format!("detector: {e}")))?;
    if let Some(m) = &map {
        for (warn, line) in marker_size_report(&model, m, args.decimate) {
            if warn {
                eprintln!("warning: {line}");
            }
        }
    }
    let start = std::time::Instant::now();
    let dets = detector.detect(&image).map_err(input_error)?;
    let detect_ms = start.elapsed().as_secs_f64() * 1e3;
    let accepted = map.as_ref().map(|m| fixes(&model, m, &dets));
    let rows: Vec<DetectionOut> = dets
        .iter()
        .map(|d| {
            let reg = map.as_ref().and_then(|m| m.lookup(d.family, d.id));
            let h = reg.map_or(args.tag_height, |r| r.height);
            let pose = crate::vision::detector::ground_pose(&model, &d.corners, h);
            DetectionOut {
                detection: d.clone(),
                pose: pose.map(|p| PoseOut {
                    x: p.x,
                    y: p.y,
                    theta: p.theta,
                }),
                side: pose.map(|p| p.side),
                role: reg.map(|r| r.role),
                accepted: accepted.as_ref().map(|a| {
                    a.iter()
                        .any(|f| (f.marker.family, f.marker.id) == (d.family, d.id))
                }),
            }
        })
        .collect();
    let mut out = serde_json::json!({
        "image": args.image.display().to_string(),
        "width": image.width,
        "height": image.height,
        "detect_ms": detect_ms,
        "detections": rows,
    });
    if let (Some(map), Some(fx)) = (map, accepted) {
        let mut scene = Scene::new(map);
        let mut obs = Observation::default();
        let frame = scene.apply(0.0, &fx, &mut obs);
        let pursuer = frame.pursuer.map(|(x, y, theta)| PoseOut { x, y, theta });
        let target = fx
            .iter()
            .filter(|f| f.marker.role == Role::Target)
            .map(carrier_pose)
            .next()
            .map(|(x, y, theta)| PoseOut { x, y, theta });
        out["pursuer"] = serde_json::to_value(pursuer)?;
        out["target"] = serde_json::to_value(target)?;
        out["obstacles"] = serde_json::to_value(frame.obstacles)?;
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

/// Flags of `vehicle-bridge tag-sheet`.
#[derive(Debug, Clone, Args)]
pub struct TagSheetArgs {
    /// Family.
    #[arg(long, default_value = "tag36h11")]
    pub family: String,
    /// Ids: `0-11` or `0,3,7`.
    #[arg(long, default_value = "0-11")]
    pub ids: String,
    /// Tags per row.
    #[arg(long, default_value_t = 4)]
    pub per_row: usize,
    /// Pixels per tag cell (at 300 dpi, 47 px ≈ 4 mm: a 10 cm tag36h11 square is 8
    /// cells).
    #[arg(long, default_value_t = 47)]
    pub cell_px: usize,
    /// Output PNG.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

fn parse_ids(s: &str) -> anyhow::Result<Vec<u32>> {
    let mut ids = Vec::new();
    for part in s.split(',') {
        let part = part.trim();
        if let Some((a, b)) = part.split_once('-') {
            let (a, b): (u32, u32) = (a.trim().parse()?, b.trim().parse()?);
            if b < a || b - a > 1000 {
                anyhow::bail!("id range `{part}`");
            }
            ids.extend(a..=b);
        } else {
            ids.push(part.parse()?);
        }
    }
    Ok(ids)
}

/// Runs `tag-sheet`: writes a PNG of printable tags.
///
/// # Errors
/// [`InputError`] for a bad family or ids; IO errors writing the file.
pub fn tag_sheet_cmd(args: &TagSheetArgs) -> anyhow::Result<()> {
    let family: Family = args.family.parse().map_err(input_error)?;
    let ids = parse_ids(&args.ids).map_err(|e| input_error(format!("--ids: {e}")))?;
    if !(1..=400).contains(&args.cell_px) {
        return Err(input_error("--cell-px: 1 to 400"));
    }
    let img = tag_sheet(family, &ids, args.per_row, args.cell_px).ok_or_else(|| {
        input_error(format!(
            "--ids: {family} has no such id (0–{})",
            family.table().code_data.len() - 1
        ))
    })?;
    std::fs::write(&args.out, img.to_png()?)
        .with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!(
        "{}: {} {family} tags, black square = {} px",
        args.out.display(),
        ids.len(),
        args.cell_px * family.table().width_at_border
    );
    Ok(())
}

/// Flags of `vehicle-bridge render-frame`.
#[derive(Debug, Clone, Args)]
pub struct RenderFrameArgs {
    /// Calibration file.
    #[arg(long, value_name = "FILE")]
    pub camera_config: PathBuf,
    /// A tag `ID:X,Y,THETA` (m, m, rad), repeated.
    #[arg(long = "tag", value_name = "ID:X,Y,THETA", required = true)]
    pub tags: Vec<String>,
    /// Family.
    #[arg(long, default_value = "tag36h11")]
    pub family: String,
    /// Side of the black square, m.
    #[arg(long, default_value_t = 0.1)]
    pub size: f64,
    /// Height of the tags' plane, m.
    #[arg(long, default_value_t = 0.0)]
    pub height: f64,
    /// Gaussian blur, px.
    #[arg(long, default_value_t = 0.8)]
    pub blur: f64,
    /// Noise, grey levels.
    #[arg(long, default_value_t = 3.0)]
    pub noise: f64,
    /// Output PNG.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// Runs `render-frame`: a synthetic frame of tags through the calibrated camera.
///
/// # Errors
/// [`InputError`] for a bad calibration, family or tag; IO errors writing the file.
pub fn render_frame(args: &RenderFrameArgs) -> anyhow::Result<()> {
    let model: CameraModel = load_calibration(&args.camera_config)?.model;
    let family: Family = args.family.parse().map_err(input_error)?;
    let mut patches = Vec::new();
    for t in &args.tags {
        let bad = || input_error(format!("--tag `{t}`: expected ID:X,Y,THETA"));
        let (id, pose) = t.split_once(':').ok_or_else(bad)?;
        let id: u32 = id.trim().parse().map_err(|_| bad())?;
        let p = crate::cli::parse_pose(pose).map_err(|_| bad())?;
        patches.push(
            Patch::tag(family, id, args.size, p.x, p.y, args.height, p.theta)
                .ok_or_else(|| input_error(format!("--tag `{t}`: {family} has no id {id}")))?,
        );
    }
    let img = render(
        &model,
        &patches,
        &RenderOptions {
            blur: args.blur,
            noise: args.noise,
            gradient: 0.2,
            vignette: 0.2,
            ..RenderOptions::default()
        },
    );
    std::fs::write(&args.out, img.to_png()?)
        .with_context(|| format!("writing {}", args.out.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marker_sizes_against_the_decimation_rule() {
        let model = Calibration::parse(DEFAULT_CALIBRATION).unwrap().model;
        // 10 cm tags on the floor, 3 m below the shipped 720p camera (f = 640 px):
        // f·s/Z = 21.3 px at the centre, less towards the corners.
        let s = ApparentSize::over_view(&model, 0.1, 0.0).unwrap();
        assert!((s.centre - 640.0 * 0.1 / 3.0).abs() < 0.1, "{s:?}");
        assert!(s.smallest < s.centre);
        // Decimation 2 (30 px) finds them nowhere, decimation 1 (20 px) about the centre.
        assert_eq!(
            view_fraction(&model, 0.1, 0.0, min_side_px(Family::Tag36h11, 2)),
            0.0
        );
        let d1 = view_fraction(&model, 0.1, 0.0, min_side_px(Family::Tag36h11, 1));
        println!(
            "10 cm on the floor, decimation 1: {:.0} % of the view",
            d1 * 100.0
        );
        assert!(d1 > 0.0 && d1 < 0.5);
        let map = TagMap::parse("size: 0.1\npursuer: [{id: 0}]").unwrap();
        let r = marker_size_report(&model, &map, 2);
        assert!(r.len() == 1 && r[0].0, "{r:?}");
        // The shipped 16 cm markers: 35.6 px at the centre at 0.12 m.
        let shipped = TagMap::parse(DEFAULT_MARKERS).unwrap();
        for (warn, line) in marker_size_report(&model, &shipped, 2) {
            println!("{warn} {line}");
        }
        let s = ApparentSize::over_view(&model, 0.16, 0.12).unwrap();
        assert!((s.centre - 640.0 * 0.16 / 2.88).abs() < 0.1, "{s:?}");
        assert_eq!(min_side_px(Family::Tag36h11, 1), 20.0);
        assert_eq!(min_side_px(Family::Tag36h11, 2), 30.0);
    }
}
