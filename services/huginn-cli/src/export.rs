//! `huginn export`: stored pairs as training data. Each pair's two views are cut from its
//! video again and written as image files, and each pair becomes one JSON line with both
//! images' paths, their intrinsics and the pose between them; the frame pairs' panorama
//! poses get a file of their own. Nothing in the database changes.

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use huginn_core::{ProjectionMap, ViewSpec, render_view};
use huginn_media::VideoReader;
use huginn_mine::MineConfig;
use huginn_store::{Store, StoredFramePair, StoredPair, VideoRecord};
use serde_json::json;
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

/// What `export.json` says the folder holds; a reader checks it before it reads the rest.
pub const FORMAT: &str = "huginn-export/1";

/// JPEG quality of the written views: high enough that the codec's blocks do not become
/// features a model trained on them learns.
const JPEG_QUALITY: u8 = 95;

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// postgres://… or sqlite:PATH.
    #[arg(long, env = "HUGINN_DATABASE_URL", default_value = crate::DEFAULT_DB)]
    pub db: String,
    /// The folder to write: pairs.jsonl, frame_pairs.jsonl, export.json and views/. It must be
    /// new, empty, or an earlier export (which is replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// Export only this video (repeat for more); default every video with stored results.
    #[arg(long = "video", value_name = "ID")]
    pub videos: Vec<String>,
    /// Look for each video as DIR/ID first, before its stored source (a video fetched over
    /// http by a worker, or one moved since it was mined).
    #[arg(long, value_name = "DIR")]
    pub media: Option<PathBuf>,
    /// Side of the written views in pixels; default the size they were mined at. A larger one
    /// is cut from the full-resolution panorama, not the one mining worked on.
    #[arg(long)]
    pub size: Option<u32>,
    /// Image format of the views.
    #[arg(long, value_enum, default_value_t = ImageKind::Jpg)]
    pub format: ImageKind,
    /// Only the view pairs whose frame pair's pose bears them out (`agrees_with_frame_pair`).
    #[arg(long)]
    pub agreeing_only: bool,
    /// Only the pairs with a metric translation.
    #[arg(long)]
    pub metric_only: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ImageKind {
    Jpg,
    Png,
}

impl ImageKind {
    fn extension(self) -> &'static str {
        match self {
            ImageKind::Jpg => "jpg",
            ImageKind::Png => "png",
        }
    }
}

/// The files an export writes at the top of its folder; only these (and `views/`) are ever
/// replaced or removed.
const WRITTEN: [&str; 3] = ["pairs.jsonl", "frame_pairs.jsonl", "export.json"];

pub fn export(args: &ExportArgs) -> anyhow::Result<()> {
    if let Some(size) = args.size
        && size < 2
    {
        bail!("--size {size}: a view needs at least 2 pixels a side");
    }
    let db = huginn_store::shown_database_url(&args.db);
    check_out_folder(&args.out)?;
    let (store, ids) = crate::block_on(async {
        let store = Store::open_existing(&args.db)
            .await
            .with_context(|| format!("opening {db}"))?;
        let mined = store.mined_video_ids(usize::MAX).await?;
        let ids = if args.videos.is_empty() {
            mined
        } else {
            for id in &args.videos {
                if !mined.contains(id) {
                    bail!(
                        "{db} holds no results for video {id:?} ({})",
                        crate::mine::held_videos(&mined)
                    );
                }
            }
            // Named twice, exported once: a second pass would repeat its lines.
            let mut seen = std::collections::HashSet::new();
            args.videos
                .iter()
                .filter(|id| seen.insert(id.as_str()))
                .cloned()
                .collect()
        };
        anyhow::Ok((store, ids))
    })??;
    if ids.is_empty() {
        bail!("{db} holds no mined video: nothing to export");
    }

    // Written first and again at the end: a folder with it is one an export may replace,
    // and `complete: false` tells a reader that the run did not finish.
    reset_out_folder(&args.out)?;
    write_manifest(args, &db, &[], false)?;
    let mut pairs_file = created(&args.out.join("pairs.jsonl"))?;
    let mut frame_pairs_file = created(&args.out.join("frame_pairs.jsonl"))?;
    let mut done = Vec::new();
    let mut failed = Vec::new();
    for id in &ids {
        match export_video(args, &store, id, &mut pairs_file, &mut frame_pairs_file) {
            Ok(counts) => {
                println!(
                    "{id}: {} pairs, {} frame pairs, {} views written",
                    counts.pairs, counts.frame_pairs, counts.views
                );
                done.push((id.clone(), counts));
            }
            Err(e) => {
                // Its lines are written only once all its views are, so only views can be
                // left of it; none should sit in the folder without a line naming it.
                let _ = std::fs::remove_dir_all(args.out.join("views").join(video_folder(id)));
                eprintln!("huginn: {id}: not exported: {}", huginn_service::error_line(&*e));
                failed.push(id.clone());
            }
        }
    }
    for (file, name) in [(pairs_file, "pairs.jsonl"), (frame_pairs_file, "frame_pairs.jsonl")] {
        let path = args.out.join(name);
        file.into_inner()
            .map_err(|e| e.into_error())
            .and_then(|f| f.sync_all())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    write_manifest(args, &db, &done, failed.is_empty())?;
    let pairs: usize = done.iter().map(|(_, c)| c.pairs).sum();
    let plural = |n: usize, what: &str| format!("{n} {what}{}", if n == 1 { "" } else { "s" });
    println!(
        "exported {} of {} to {}",
        plural(pairs, "pair"),
        plural(done.len(), "video"),
        args.out.display()
    );
    if !failed.is_empty() {
        bail!(
            "{} of {} videos not exported ({}); the others are in {}",
            failed.len(),
            ids.len(),
            failed.join(", "),
            args.out.display()
        );
    }
    Ok(())
}

/// What one video's export wrote.
#[derive(Debug, Clone, Copy, Default)]
struct Counts {
    pairs: usize,
    frame_pairs: usize,
    views: usize,
}

/// A view to cut: its angles in thousandths of a degree, which also name its file (two pairs
/// on one view share the file; a thousandth of a degree is 0.01 px on a 512-px view).
type ViewKey = (i64, i64);

fn millidegrees(deg: f64) -> i64 {
    (deg * 1000.0).round() as i64
}

fn view_file(frame: u32, (yaw, pitch): ViewKey, kind: ImageKind) -> String {
    let deg = |m: i64| {
        format!(
            "{}{:03}.{:03}",
            if m < 0 { "-" } else { "+" },
            m.abs() / 1000,
            m.abs() % 1000
        )
    };
    format!("{frame:06}_y{}_p{}.{}", deg(yaw), deg(pitch), kind.extension())
}

/// The folder a video's views go in: its id where that is a plain file name, else the id
/// with every other character replaced and a hash of the whole id, so two ids never share one.
pub fn video_folder(id: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-');
    if !id.is_empty() && id.chars().all(plain) && !id.starts_with('.') {
        return id.to_owned();
    }
    let cleaned: String = id.chars().take(64).map(|c| if plain(c) { c } else { '_' }).collect();
    // FNV-1a: stable across versions and platforms, unlike std's hasher.
    let hash = id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    });
    format!("{}-{hash:016x}", cleaned.trim_start_matches('.'))
}

fn export_video(
    args: &ExportArgs,
    store: &Store,
    id: &str,
    pairs_file: &mut std::io::BufWriter<std::fs::File>,
    frame_pairs_file: &mut std::io::BufWriter<std::fs::File>,
) -> anyhow::Result<Counts> {
    let (record, (pairs, frame_pairs, parameters)) = crate::block_on(read_one_commit(
        async || {
            let record = store.video(id).await?;
            anyhow::Ok((record.committed_epoch, record))
        },
        async || {
            let pairs = store.stored_pairs(id).await?;
            let frame_pairs = store.stored_frame_pairs(id).await?;
            let parameters = store.mined_parameters(id).await?;
            anyhow::Ok((pairs, frame_pairs, parameters))
        },
    ))??;
    let config = MineConfig::from_stored(&parameters).context("its stored parameter set")?;
    let pairs: Vec<StoredPair> = pairs
        .into_iter()
        .filter(|p| !args.agreeing_only || p.agrees_with_frame_pair == Some(true))
        .filter(|p| !args.metric_only || p.translation_m.is_some())
        .collect();
    let frame_pairs: Vec<&StoredFramePair> = frame_pairs
        .iter()
        .filter(|f| !args.metric_only || f.translation_m.is_some())
        .collect();

    // Every view the pairs need, by frame, with the time the frame was mined at.
    let mut needed: BTreeMap<u32, (f64, BTreeMap<ViewKey, ViewSpec>)> = BTreeMap::new();
    let mut spec_of = |frame: u32, time_s: f64, a: &huginn_store::Angles, p: &StoredPair| {
        let key = (millidegrees(a.yaw_deg), millidegrees(a.pitch_deg));
        let size = args.size.unwrap_or(p.size_px);
        let spec = ViewSpec::square(key.0 as f64 / 1000.0, key.1 as f64 / 1000.0, p.fov_deg, size);
        needed
            .entry(frame)
            .or_insert((time_s, BTreeMap::new()))
            .1
            .insert(key, spec);
        key
    };
    let mut keys = Vec::with_capacity(pairs.len());
    for p in &pairs {
        let a = spec_of(p.frame_a, p.time_a_s, &p.a, p);
        let b = spec_of(p.frame_b, p.time_b_s, &p.b, p);
        keys.push((a, b));
    }
    let folder = video_folder(id);
    let views_dir = args.out.join("views").join(&folder);
    let mut counts = Counts::default();
    if !needed.is_empty() {
        std::fs::create_dir_all(&views_dir).with_context(|| format!("creating {}", views_dir.display()))?;
        let path = video_path(args, &record)?;
        counts.views = cut_views(&path, &record, &config, args, &needed, &views_dir)?;
    }

    let relative = |frame: u32, key: ViewKey| format!("views/{folder}/{}", view_file(frame, key, args.format));
    for (p, (a, b)) in pairs.iter().zip(&keys) {
        let size = args.size.unwrap_or(p.size_px);
        let spec = ViewSpec::square(0.0, 0.0, p.fov_deg, size);
        let k = spec.intrinsics();
        let view = |key: &ViewKey| json!({"yaw_deg": key.0 as f64 / 1000.0, "pitch_deg": key.1 as f64 / 1000.0});
        let line = json!({
            "video_id": id,
            "frame_a": p.frame_a,
            "frame_b": p.frame_b,
            "time_a_s": p.time_a_s,
            "time_b_s": p.time_b_s,
            "image_a": relative(p.frame_a, *a),
            "image_b": relative(p.frame_b, *b),
            "view_a": view(a),
            "view_b": view(b),
            "fov_deg": p.fov_deg,
            "width": size,
            "height": size,
            "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
            "mu": p.mu,
            "found_by": p.found_by,
            "refined": p.refined,
            "agrees_with_frame_pair": p.agrees_with_frame_pair,
        });
        let line = with_pose(
            line,
            &p.rotation,
            p.translation_m,
            p.translation_direction,
            &p.scale_source,
            p.scale_borrowed,
        );
        writeln!(pairs_file, "{line}").context("writing pairs.jsonl")?;
        counts.pairs += 1;
    }
    for f in &frame_pairs {
        let line = json!({
            "video_id": id,
            "frame_a": f.frame_a,
            "frame_b": f.frame_b,
            "time_a_s": f.time_a_s,
            "time_b_s": f.time_b_s,
            "view_pairs": f.view_pairs,
        });
        let line = with_pose(
            line,
            &f.rotation,
            f.translation_m,
            f.translation_direction,
            &f.scale_source,
            f.scale_borrowed,
        );
        writeln!(frame_pairs_file, "{line}").context("writing frame_pairs.jsonl")?;
        counts.frame_pairs += 1;
    }
    Ok(counts)
}

/// How many times [`read_one_commit`] reads a video's results before giving up on it.
const READ_TRIES: usize = 3;

/// A video's results as one commit left them. The reads are separate queries, and a run
/// mining the video again (`huginn mine --replace`, a worker) may commit between them, which
/// would mix two minings' pairs, frame pairs and parameters in one export. Each commit sets
/// the video's `committed_epoch` to its own lease's epoch, and every lease has a new one, so
/// the same epoch before and after the reads means no commit came between: otherwise the
/// results are read again, [`READ_TRIES`] times at most. `committed` returns the epoch and
/// the record it was read from; the one read after the results is returned with them.
async fn read_one_commit<R, T>(
    mut committed: impl AsyncFnMut() -> anyhow::Result<(Option<i64>, R)>,
    mut read: impl AsyncFnMut() -> anyhow::Result<T>,
) -> anyhow::Result<(R, T)> {
    let mut before = committed().await?.0;
    for _ in 0..READ_TRIES {
        let results = read().await?;
        let (after, now) = committed().await?;
        if after == before {
            return Ok((now, results));
        }
        before = after;
    }
    bail!(
        "its results were replaced {READ_TRIES} times while they were read (another run is \
         mining it again); export it once that run has finished"
    )
}

/// `line` with a pose's fields, written the same way for view pairs and frame pairs.
fn with_pose(
    mut line: serde_json::Value,
    rotation: &huginn_core::Quaternion,
    translation_m: Option<[f64; 3]>,
    direction: Option<[f64; 3]>,
    scale_source: &str,
    scale_borrowed: bool,
) -> serde_json::Value {
    let pose = json!({
        "rotation_b_from_a": rotation.rotation_matrix(),
        "quaternion_b_from_a": rotation,
        "translation_m": translation_m,
        "translation_direction": direction,
        "scale_source": scale_source,
        "scale_borrowed": scale_borrowed,
    });
    if let (Some(line), serde_json::Value::Object(pose)) = (line.as_object_mut(), pose) {
        line.extend(pose);
    }
    line
}

/// Where the video's file is: DIR/ID under `--media` when that exists, else its stored
/// `file://` source. Anything else is named with what to do about it.
fn video_path(args: &ExportArgs, record: &VideoRecord) -> anyhow::Result<PathBuf> {
    if let Some(dir) = &args.media {
        let candidate = dir.join(&record.id);
        if candidate.is_file() {
            return Ok(candidate);
        }
    }
    let source = huginn_store::redacted_source(&record.source_uri);
    let looked = match &args.media {
        Some(dir) => format!(" nor in --media {}", dir.display()),
        None => String::new(),
    };
    match record.source_uri.strip_prefix("file://") {
        Some(path) if Path::new(path).is_file() => Ok(PathBuf::from(path)),
        Some(_) => bail!(
            "its video is no longer at {source}{looked}; --media DIR finds it as DIR/{}",
            record.id
        ),
        None => bail!(
            "its video's source {source} is not a local file{looked}; fetch it and give --media DIR \
             (the file as DIR/{})",
            record.id
        ),
    }
}

/// Decodes the video as it was mined (the same sampling rate, hence the same frames), cuts
/// each needed frame's views as they were cut for the model, and writes them. Returns how
/// many it wrote. Frames are decoded in order and dropped once cut, so memory stays that of
/// one panorama whatever the video's length.
fn cut_views(
    path: &Path,
    record: &VideoRecord,
    config: &MineConfig,
    args: &ExportArgs,
    needed: &BTreeMap<u32, (f64, BTreeMap<ViewKey, ViewSpec>)>,
    views_dir: &Path,
) -> anyhow::Result<usize> {
    let reader = VideoReader::open(path)?;
    let (pw, ph) = (reader.info().panorama.width, reader.info().panorama.height);
    // The frame times below are the real check; this one names a wrong file before decoding.
    if let (Some(w), Some(h)) = (record.width, record.height)
        && i64::from(w) * i64::from(ph) != i64::from(h) * i64::from(pw)
    {
        bail!(
            "{}: its panorama is {pw}×{ph}, but the video mined as {} was {w}×{h}: another video",
            path.display(),
            record.id
        );
    }
    // One size for every view of the run (`--size` or the mined one): at the mined size the
    // views are cut as mining cut them, from its working panorama; larger, from full resolution.
    let from_full_resolution = args.size.is_some_and(|size| size > config.size_px);
    let working = huginn_mine::working_size(pw, ph, config.working_width);
    let mut maps: HashMap<[u64; 6], ProjectionMap> = HashMap::new();
    let mut written = 0;
    let mut cut = std::collections::BTreeSet::new();
    let last = needed.keys().next_back().copied().unwrap_or(0);
    for frame in reader.sample(config.rate_fps)? {
        let frame = frame?;
        let Ok(index) = u32::try_from(frame.index) else { break };
        if index > last {
            break;
        }
        let Some((time_s, views)) = needed.get(&index) else {
            continue;
        };
        if (frame.time_s - time_s).abs() > 1e-6 {
            bail!(
                "{}: frame {index} is at {:.6} s here but was mined at {time_s:.6} s: not the video that was mined",
                path.display(),
                frame.time_s
            );
        }
        let pano = if from_full_resolution {
            frame.image
        } else {
            huginn_mine::working_panorama(frame.image, working)
        };
        for (key, spec) in views {
            let map_key = spec.bits();
            if !maps.contains_key(&map_key) {
                // The default views recur every frame; a refined view's angles seldom do. A map
                // of a 512-px view is 2 MiB, so the cache is kept small.
                if maps.len() >= 16 {
                    maps.clear();
                }
                let map =
                    ProjectionMap::new(*spec, pano.width(), pano.height()).with_context(|| format!("view {spec:?}"))?;
                maps.insert(map_key, map);
            }
            let view = render_view(&pano, &maps[&map_key]);
            let file = views_dir.join(view_file(index, *key, args.format));
            save_view(&view, &file, args.format)?;
            written += 1;
        }
        cut.insert(index);
        if cut.len() == needed.len() {
            break;
        }
    }
    if let Some((index, (time_s, _))) = needed.iter().find(|(k, _)| !cut.contains(k)) {
        bail!(
            "{}: the video ends before frame {index}, mined at {time_s:.3} s: not the video that was mined",
            path.display()
        );
    }
    Ok(written)
}

fn save_view(view: &image::RgbImage, path: &Path, kind: ImageKind) -> anyhow::Result<()> {
    let written = match kind {
        ImageKind::Png => view.save_with_format(path, image::ImageFormat::Png),
        ImageKind::Jpg => std::fs::File::create(path)
            .map_err(image::ImageError::IoError)
            .and_then(|f| {
                let mut out = std::io::BufWriter::new(f);
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, JPEG_QUALITY).encode_image(view)?;
                out.flush().map_err(image::ImageError::IoError)
            }),
    };
    written.with_context(|| format!("writing {}", path.display()))
}

fn created(path: &Path) -> anyhow::Result<std::io::BufWriter<std::fs::File>> {
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    Ok(std::io::BufWriter::new(file))
}

/// `--out` must be absent, empty, or an earlier export (its `export.json` names this format):
/// anything else may hold a user's files, which an export must not mix with or replace.
fn check_out_folder(out: &Path) -> anyhow::Result<()> {
    let entries = match std::fs::read_dir(out) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e).with_context(|| format!("--out {}", out.display())),
    };
    if entries.count() == 0 {
        return Ok(());
    }
    let manifest = std::fs::read_to_string(out.join("export.json")).ok();
    let ours = manifest
        .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
        .is_some_and(|m| m["format"] == FORMAT);
    if !ours {
        bail!(
            "--out {}: holds files that no earlier huginn export wrote (no export.json of its own); \
             nothing written: give a new or empty folder",
            out.display()
        );
    }
    Ok(())
}

/// Removes what an earlier export wrote there (only its own files), so that no view or line
/// of a pair since filtered out or re-mined is left beside the new ones.
fn reset_out_folder(out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating --out {}", out.display()))?;
    let views = out.join("views");
    if views.exists() {
        std::fs::remove_dir_all(&views).with_context(|| format!("removing the earlier {}", views.display()))?;
    }
    for name in WRITTEN {
        let path = out.join(name);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e).with_context(|| format!("removing the earlier {}", path.display())),
        }
    }
    Ok(())
}

fn write_manifest(args: &ExportArgs, db: &str, done: &[(String, Counts)], complete: bool) -> anyhow::Result<()> {
    let videos: Vec<_> = done
        .iter()
        .map(|(id, c)| {
            json!({"video_id": id, "folder": format!("views/{}", video_folder(id)), "pairs": c.pairs,
                   "frame_pairs": c.frame_pairs, "views": c.views})
        })
        .collect();
    let manifest = json!({
        "format": FORMAT,
        "complete": complete,
        "database": db,
        "huginn": env!("CARGO_PKG_VERSION"),
        "filters": {"agreeing_only": args.agreeing_only, "metric_only": args.metric_only},
        "image_format": args.format.extension(),
        "size_px": args.size,
        "conventions": {
            "pose": "x_b = R·x_a + t between camera frames (OpenCV: x right, y down, z forward); R = rotation_b_from_a, row-major; t in metres (translation_m), or only its unit direction where no scale was found",
            "views": "+yaw turns right, +pitch looks up; horizontal field of view; f = (size − 1) / (2·tan(fov/2)), principal point at the image centre",
            "frame_pairs": "between panorama frames: the camera frame of the view at yaw 0, pitch 0",
        },
        "videos": videos,
    });
    let path = args.out.join("export.json");
    std::fs::write(&path, format!("{}\n", serde_json::to_string_pretty(&manifest)?))
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn view_files_name_their_frame_and_angles() {
        assert_eq!(
            view_file(12, (90_000, -5_250), ImageKind::Jpg),
            "000012_y+090.000_p-005.250.jpg"
        );
        assert_eq!(
            view_file(0, (-80_123, 0), ImageKind::Png),
            "000000_y-080.123_p+000.000.png"
        );
        assert_eq!(millidegrees(-80.1234), -80_123);
        assert_eq!(millidegrees(269.9996), 270_000);
    }

    /// A commit between the reads (the epoch moves) makes them read again; results read
    /// between two equal epochs are returned with the later record.
    #[test]
    fn results_are_read_again_when_a_commit_lands_between_the_reads() {
        let read_with = |epochs: Vec<Option<i64>>| {
            let mut epochs = epochs.into_iter();
            let mut reads = 0;
            let result = crate::block_on(read_one_commit(
                async || {
                    let epoch = epochs.next().expect("no more epoch reads than given");
                    anyhow::Ok((epoch, format!("record at {epoch:?}")))
                },
                async || {
                    reads += 1;
                    anyhow::Ok(reads)
                },
            ))
            .unwrap();
            (result.map_err(|e| e.to_string()), reads)
        };
        assert_eq!(
            read_with(vec![Some(1), Some(1)]),
            (Ok(("record at Some(1)".into(), 1)), 1)
        );
        // Mined again during the first read: read once more, at the new commit.
        assert_eq!(
            read_with(vec![Some(1), Some(2), Some(2)]),
            (Ok(("record at Some(2)".into(), 2)), 2)
        );
        // Replaced on every read: named, not exported from a mix.
        let (refused, reads) = read_with(vec![Some(1), Some(2), Some(3), Some(4)]);
        assert_eq!(reads, READ_TRIES);
        let message = refused.unwrap_err();
        assert!(message.contains("replaced 3 times"), "{message}");
    }

    #[test]
    fn a_plain_id_is_its_own_folder_and_any_other_gets_a_distinct_one() {
        assert_eq!(video_folder("video.mp4"), "video.mp4");
        let (a, b) = (video_folder("street/one.mp4"), video_folder("street_one.mp4"));
        assert_ne!(a, b);
        assert!(a.starts_with("street_one.mp4-"), "{a}");
        assert!(!video_folder("..").starts_with('.'));
        assert!(!video_folder("../x").contains('/'));
        assert_ne!(video_folder("a?x=1"), video_folder("a?x=2"));
    }
}
