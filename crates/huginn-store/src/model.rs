//! The rows a video's results are made of, and the checks they pass before any write.
//!
//! Validation here gives errors that name the row and the problem; the schema's CHECK
//! constraints are the backstop for anything that reaches the database another way.

use serde::{Deserialize, Serialize};

pub use huginn_core::Quaternion;

/// How a pose's translation got its metres.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScaleSource {
    DepthModel,
    CameraHeight,
    /// Synthetic ground truth (the demo's and evaluation's oracle), never a model's estimate.
    Truth,
    /// No scale could be fitted: the translation is unknown and stored as NULL.
    None,
}

impl ScaleSource {
    pub fn as_str(self) -> &'static str {
        match self {
            ScaleSource::DepthModel => "depth_model",
            ScaleSource::CameraHeight => "camera_height",
            ScaleSource::Truth => "truth",
            ScaleSource::None => "none",
        }
    }
}

/// Which stage of the search found a pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FoundBy {
    Window,
    Propagation,
}

impl FoundBy {
    pub fn as_str(self) -> &'static str {
        match self {
            FoundBy::Window => "window",
            FoundBy::Propagation => "propagation",
        }
    }
}

/// A submitted batch of videos.
#[derive(Debug, Clone, PartialEq)]
pub struct NewJob {
    /// A repeated submit with the same key returns the first job instead of a new one.
    pub idempotency_key: Option<String>,
    pub parameter_set_id: i64,
    pub priority: i32,
}

/// A video as a manifest or a client describes it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NewVideo {
    pub id: String,
    pub source_uri: String,
    pub title: Option<String>,
    pub duration_s: Option<f64>,
    pub category: Option<String>,
    pub width: Option<i32>,
    pub height: Option<i32>,
    pub fps: Option<f64>,
    /// The rest of the manifest row.
    pub metadata: serde_json::Value,
    pub projection: Option<String>,
}

/// Whether two source URIs name the same video, so that an id given again with either is the
/// video the store already holds. Equal text does; so do two http(s) URLs that differ only
/// from `?` or `#` on: a signed URL (S3, GCS, a CDN's token) carries its signature and expiry
/// in the query, so the same object comes back with a new query every time it is submitted.
/// (A URL whose query is the identity, such as a YouTube watch page, has an id of its own:
/// two of them under one id are one video to the store either way.)
pub fn same_source(a: &str, b: &str) -> bool {
    fn without_query(uri: &str) -> Option<&str> {
        (uri.starts_with("http://") || uri.starts_with("https://")).then(|| uri.split(['?', '#']).next().unwrap_or(uri))
    }
    a == b || matches!((without_query(a), without_query(b)), (Some(x), Some(y)) if x == y)
}

/// A source URI as error messages and logs may show it: a URL (`scheme://…`, but not a
/// `file://` path) without its query, fragment and user info, with `?…` where a query or
/// fragment was cut; anything else as it is. A signed URL carries its signature and expiry in
/// the query, and a URL may carry a password before its `@`, while an error naming the source
/// reaches logs, the video's `last_error`, the dead letters and other jobs' clients, which
/// more people read than may fetch the object. What is left still names the object.
pub fn redacted_source(uri: &str) -> String {
    let Some((scheme, rest)) = uri.split_once("://") else {
        return uri.to_owned();
    };
    if scheme == "file" {
        return uri.to_owned();
    }
    let (before_query, cut) = match rest.split_once(['?', '#']) {
        Some((before, _)) => (before, true),
        None => (rest, false),
    };
    let (authority, path) = before_query.split_at(before_query.find('/').unwrap_or(before_query.len()));
    let host = authority.rsplit_once('@').map_or(authority, |(_, host)| host);
    format!("{scheme}://{host}{path}{}", if cut { "?…" } else { "" })
}

/// A database URL (Postgres, SQLite, Redis) as messages may show it: a password in its user
/// info or its query (`password=`) replaced by `…`, the rest as it is, so that the user, host,
/// port and database still say which one. An error naming the database reaches terminals, CI
/// logs and the services' logs.
pub fn shown_database_url(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_owned();
    };
    // User info runs to the last `@`, wherever the first `/` or `?` is: a password typed
    // without percent-encoding may hold either, and mistaking one for the path would show it.
    let (user_info, after) = match rest.rsplit_once('@') {
        Some((user_info, after)) => (Some(user_info), after),
        None => (None, rest),
    };
    let user_info = user_info.map(|u| match u.split_once(':') {
        Some((user, _password)) => format!("{user}:…@"),
        None => format!("{u}@"),
    });
    let (before_query, query) = match after.split_once('?') {
        Some((before, query)) => (before, Some(query)),
        None => (after, None),
    };
    let query = query.map(|q| {
        let parameters: Vec<String> = q
            .split('&')
            .map(|p| match p.split_once('=') {
                Some((key, _)) if key.eq_ignore_ascii_case("password") => format!("{key}=…"),
                _ => p.to_owned(),
            })
            .collect();
        format!("?{}", parameters.join("&"))
    });
    format!(
        "{scheme}://{}{before_query}{}",
        user_info.unwrap_or_default(),
        query.unwrap_or_default()
    )
}

/// One sampled frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRow {
    pub index: u32,
    pub time_s: f64,
    pub width: u32,
    pub height: u32,
}

/// Yaw and pitch of one view, in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Angles {
    pub yaw_deg: f64,
    pub pitch_deg: f64,
}

/// A kept view pair: the pose of view b in view a's camera frame (x_b = R·x_a + t).
#[derive(Debug, Clone, PartialEq)]
pub struct PairRow {
    pub frame_a: u32,
    pub frame_b: u32,
    /// Index of each side's initial view in the parameter set's view list.
    pub view_a: u16,
    pub view_b: u16,
    pub time_a_s: f64,
    pub time_b_s: f64,
    /// The views as stored (after refinement, if any).
    pub a: Angles,
    pub b: Angles,
    /// Where refinement started.
    pub initial_a: Angles,
    pub initial_b: Angles,
    pub fov_deg: f64,
    pub size_px: u32,
    pub mu: f64,
    pub rotation: Quaternion,
    /// Metres; `None` exactly when `scale_source` is `None`.
    pub translation_m: Option<[f64; 3]>,
    /// Unit direction of the translation, in the same frame as `translation_m`. A pair with no
    /// scale keeps it, so its baseline's direction is not lost with its length; with a scale it
    /// is the metric translation's own direction. `None` only where a model gave no direction.
    pub translation_direction: Option<[f64; 3]>,
    pub sigma: Option<f64>,
    pub scale_source: ScaleSource,
    /// The scale was not fitted to this frame pair's own views but borrowed from the metric
    /// poses of two frame pairs through a frame they share (`scale_source` is theirs).
    pub scale_borrowed: bool,
    /// Its rotation between the panoramas agrees with its frame pair's largest agreeing group
    /// of view pairs (the group the frame pair's pose is taken over); a view pair that does
    /// not keeps its own pose, most likely a wrong one.
    pub agrees_with_frame_pair: bool,
    pub found_by: FoundBy,
    pub refined: bool,
    pub model_name: String,
    pub model_version: String,
}

impl PairRow {
    /// Length of the metric translation, if there is one.
    pub fn translation_norm_m(&self) -> Option<f64> {
        self.translation_m.map(length)
    }
}

/// The panorama-to-panorama pose of frame b in frame a.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePairRow {
    pub frame_a: u32,
    pub frame_b: u32,
    pub rotation: Quaternion,
    pub translation_m: Option<[f64; 3]>,
    /// As [`PairRow::translation_direction`].
    pub translation_direction: Option<[f64; 3]>,
    pub sigma: Option<f64>,
    pub scale_source: ScaleSource,
    /// As [`PairRow::scale_borrowed`].
    pub scale_borrowed: bool,
    /// How many view pairs support it.
    pub view_pairs: u32,
}

/// Everything one mining run of a video produced, committed as one unit.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoResults {
    pub parameter_set_id: i64,
    pub frames: Vec<FrameRow>,
    pub pairs: Vec<PairRow>,
    pub frame_pairs: Vec<FramePairRow>,
    pub summary: serde_json::Value,
}

/// How far a quaternion's or a direction's norm may be from 1, and a direction from its
/// metric translation's.
pub const UNIT_TOLERANCE: f64 = 1e-6;

/// The Euclidean length of a translation or a direction.
fn length(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The unit direction of a translation, `None` for a zero or non-finite one.
pub fn unit_direction(t: [f64; 3]) -> Option<[f64; 3]> {
    let norm = length(t);
    (norm > 0.0 && norm.is_finite()).then(|| t.map(|x| x / norm))
}

/// A row that must not be stored, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct RowProblem {
    pub row: String,
    pub problem: String,
}

fn check_finite(row: &str, fields: &[(&str, f64)]) -> Result<(), RowProblem> {
    for (name, v) in fields {
        if !v.is_finite() {
            return Err(RowProblem {
                row: row.to_owned(),
                problem: format!("{name} is {v}, not a finite number"),
            });
        }
    }
    Ok(())
}

fn check_pose(
    row: &str,
    q: &Quaternion,
    (t, direction): (&Option<[f64; 3]>, &Option<[f64; 3]>),
    sigma: Option<f64>,
    (source, borrowed): (ScaleSource, bool),
) -> Result<(), RowProblem> {
    let bad = |problem: String| RowProblem {
        row: row.to_owned(),
        problem,
    };
    check_finite(row, &[("qw", q.w), ("qx", q.x), ("qy", q.y), ("qz", q.z)])?;
    if (q.norm() - 1.0).abs() >= UNIT_TOLERANCE {
        return Err(bad(format!(
            "rotation quaternion has norm {} (must be 1 within {UNIT_TOLERANCE})",
            q.norm()
        )));
    }
    if let Some(t) = t {
        check_finite(row, &[("tx_m", t[0]), ("ty_m", t[1]), ("tz_m", t[2])])?;
    }
    if t.is_none() != (source == ScaleSource::None) {
        return Err(bad(format!(
            "translation {} but scale source {}",
            if t.is_some() { "present" } else { "missing" },
            source.as_str()
        )));
    }
    if borrowed && t.is_none() {
        return Err(bad("scale borrowed but no translation".into()));
    }
    if let Some(d) = direction {
        check_finite(row, &[("dir_x", d[0]), ("dir_y", d[1]), ("dir_z", d[2])])?;
        let norm = length(*d);
        if (norm - 1.0).abs() >= UNIT_TOLERANCE {
            return Err(bad(format!(
                "translation direction has norm {norm} (must be 1 within {UNIT_TOLERANCE})"
            )));
        }
    }
    // A metric translation has a direction, and it is the direction stored beside it: two
    // columns that could disagree would leave an analyst to guess which one is the pose.
    if let Some(own) = t.and_then(unit_direction) {
        match direction {
            None => return Err(bad("metric translation but no translation direction".into())),
            Some(d) if (0..3).any(|k| (d[k] - own[k]).abs() >= UNIT_TOLERANCE) => {
                return Err(bad(format!(
                    "translation direction {d:?} is not the direction {own:?} of the metric translation"
                )));
            }
            Some(_) => {}
        }
    }
    if let Some(s) = sigma
        && !(s.is_finite() && s > 0.0)
    {
        return Err(bad(format!("scale σ = {s} must be a positive finite number")));
    }
    Ok(())
}

impl VideoResults {
    /// Checks every row; the first problem found is returned.
    pub fn validate(&self) -> Result<(), RowProblem> {
        let mut seen = std::collections::HashSet::new();
        for f in &self.frames {
            let row = format!("frame {}", f.index);
            check_finite(&row, &[("time_s", f.time_s)])?;
            if f.time_s < 0.0 || f.width == 0 || f.height == 0 {
                return Err(RowProblem {
                    row,
                    problem: format!(
                        "time {} s and size {}×{} must be non-negative and non-empty",
                        f.time_s, f.width, f.height
                    ),
                });
            }
            if !seen.insert(f.index) {
                return Err(RowProblem {
                    row,
                    problem: "appears twice".into(),
                });
            }
        }
        let frame_exists = |i: u32| seen.contains(&i);
        let order = |row: &str, a: u32, b: u32| -> Result<(), RowProblem> {
            if a >= b {
                return Err(RowProblem {
                    row: row.to_owned(),
                    problem: format!("frame a ({a}) must come before frame b ({b})"),
                });
            }
            for i in [a, b] {
                if !frame_exists(i) {
                    return Err(RowProblem {
                        row: row.to_owned(),
                        problem: format!("refers to frame {i}, which is not among the video's frames"),
                    });
                }
            }
            Ok(())
        };
        let mut keys = std::collections::HashSet::new();
        for p in &self.pairs {
            let row = format!(
                "pair of frames ({}, {}) views ({}, {})",
                p.frame_a, p.frame_b, p.view_a, p.view_b
            );
            order(&row, p.frame_a, p.frame_b)?;
            check_finite(
                &row,
                &[
                    ("time_a_s", p.time_a_s),
                    ("time_b_s", p.time_b_s),
                    ("yaw_a_deg", p.a.yaw_deg),
                    ("pitch_a_deg", p.a.pitch_deg),
                    ("yaw_b_deg", p.b.yaw_deg),
                    ("pitch_b_deg", p.b.pitch_deg),
                    ("initial_yaw_a_deg", p.initial_a.yaw_deg),
                    ("initial_pitch_a_deg", p.initial_a.pitch_deg),
                    ("initial_yaw_b_deg", p.initial_b.yaw_deg),
                    ("initial_pitch_b_deg", p.initial_b.pitch_deg),
                    ("fov_deg", p.fov_deg),
                    ("mu", p.mu),
                ],
            )?;
            if p.time_a_s >= p.time_b_s {
                return Err(RowProblem {
                    row,
                    problem: format!("time a ({} s) must be before time b ({} s)", p.time_a_s, p.time_b_s),
                });
            }
            if !(p.fov_deg > 0.0 && p.fov_deg < 180.0) || p.size_px < 2 {
                return Err(RowProblem {
                    row,
                    problem: format!("view of {}° and {} px is not a valid view", p.fov_deg, p.size_px),
                });
            }
            check_pose(
                &row,
                &p.rotation,
                (&p.translation_m, &p.translation_direction),
                p.sigma,
                (p.scale_source, p.scale_borrowed),
            )?;
            if !keys.insert((p.frame_a, p.frame_b, p.view_a, p.view_b)) {
                return Err(RowProblem {
                    row,
                    problem: "appears twice".into(),
                });
            }
        }
        let mut keys = std::collections::HashSet::new();
        for fp in &self.frame_pairs {
            let row = format!("frame pair ({}, {})", fp.frame_a, fp.frame_b);
            order(&row, fp.frame_a, fp.frame_b)?;
            check_pose(
                &row,
                &fp.rotation,
                (&fp.translation_m, &fp.translation_direction),
                fp.sigma,
                (fp.scale_source, fp.scale_borrowed),
            )?;
            if fp.view_pairs == 0 || !keys.insert((fp.frame_a, fp.frame_b)) {
                return Err(RowProblem {
                    row,
                    problem: "needs at least one supporting view pair and must appear once".into(),
                });
            }
        }
        Ok(())
    }
}

/// "key A first, B second" for each setting whose values differ between two parameter sets
/// (or configs), nested tables by dotted key (`refine.max_calls`; the mining config's own
/// `mine.` prefix left off, so a setting reads as mine.toml writes it). Why here: `huginn
/// mine` says how a stored video's settings differ from a run's, and the coordinator how a
/// repeated submit's differ from its job's, in the same words.
pub fn setting_differences(
    first: &serde_json::Value,
    second: &serde_json::Value,
    (first_said, second_said): (&str, &str),
) -> Vec<String> {
    use std::collections::{BTreeMap, BTreeSet};
    fn leaves(prefix: String, v: &serde_json::Value, out: &mut BTreeMap<String, serde_json::Value>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, v) in m {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    leaves(key, v, out);
                }
            }
            other => {
                out.insert(prefix, other.clone());
            }
        }
    }
    let (mut a, mut b) = (BTreeMap::new(), BTreeMap::new());
    leaves(String::new(), first, &mut a);
    leaves(String::new(), second, &mut b);
    let none = serde_json::Value::Null;
    let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| {
            format!(
                "{} {} {first_said}, {} {second_said}",
                k.strip_prefix("mine.").unwrap_or(k),
                a.get(k).unwrap_or(&none),
                b.get(k).unwrap_or(&none)
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::{redacted_source, same_source, setting_differences, shown_database_url};

    #[test]
    fn settings_differ_by_dotted_key_as_mine_toml_writes_them() {
        let job = serde_json::json!({"mine": {"rate_fps": 1.0, "refine": {"max_calls": 4}}, "model": "sift"});
        let here =
            serde_json::json!({"mine": {"rate_fps": 2.0, "refine": {"max_calls": 4}}, "model": "sift", "extra": true});
        assert_eq!(
            setting_differences(&job, &here, ("in the job", "here")),
            ["extra null in the job, true here", "rate_fps 1.0 in the job, 2.0 here"]
        );
        assert!(setting_differences(&job, &job, ("a", "b")).is_empty());
    }

    #[test]
    fn a_database_url_is_shown_without_its_password() {
        for (url, shown) in [
            ("postgres://huginn@db:5432/huginn", "postgres://huginn@db:5432/huginn"),
            (
                "postgres://huginn:s3cr3t@db:5432/huginn",
                "postgres://huginn:…@db:5432/huginn",
            ),
            // A password may hold an @, a / or a ? typed as they are; the host follows the
            // last @.
            ("postgres://huginn:s3@cr3t@db/huginn", "postgres://huginn:…@db/huginn"),
            ("postgres://huginn:s3/cr?3t@db/huginn", "postgres://huginn:…@db/huginn"),
            (
                "postgres://db/huginn?sslmode=require&password=s3cr3t",
                "postgres://db/huginn?sslmode=require&password=…",
            ),
            ("postgres://u:s3cr3t@db", "postgres://u:…@db"),
            ("sqlite:huginn.db", "sqlite:huginn.db"),
            ("sqlite://huginn.db?mode=rwc", "sqlite://huginn.db?mode=rwc"),
        ] {
            assert_eq!(shown_database_url(url), shown, "{url}");
        }
    }

    #[test]
    fn a_source_is_shown_without_its_query_fragment_or_user_info() {
        for (uri, shown) in [
            ("https://bucket.example/a/clip.mp4", "https://bucket.example/a/clip.mp4"),
            (
                "https://bucket.example/a/clip.mp4?X-Amz-Signature=s3cr3t&X-Amz-Expires=60",
                "https://bucket.example/a/clip.mp4?…",
            ),
            (
                "https://user:s3cr3t@cdn.example:8443/v.mp4#t=5",
                "https://cdn.example:8443/v.mp4?…",
            ),
            ("http://[::1]:8080/v.mp4?token=s3cr3t", "http://[::1]:8080/v.mp4?…"),
            ("https://tok@cdn.example?sig=s3cr3t", "https://cdn.example?…"),
            // An @ in the path is not user info.
            ("https://cdn.example/v@2x.mp4", "https://cdn.example/v@2x.mp4"),
            ("s3://bucket/v.mp4?X-Amz-Signature=s3cr3t", "s3://bucket/v.mp4?…"),
            // A file's name is all path, and a YouTube id has no secret.
            ("file:///data/what?.mp4", "file:///data/what?.mp4"),
            ("youtube:dQw4w9WgXcQ", "youtube:dQw4w9WgXcQ"),
            ("/data/clip.mp4", "/data/clip.mp4"),
        ] {
            assert_eq!(redacted_source(uri), shown, "{uri}");
        }
    }

    #[test]
    fn a_source_is_the_same_up_to_a_signed_urls_query() {
        assert!(same_source("file:///v/a.mp4", "file:///v/a.mp4"));
        assert!(!same_source("file:///v/a.mp4", "file:///w/a.mp4"));
        assert!(same_source(
            "https://b.example/a.mp4?X-Amz-Signature=1&X-Amz-Expires=60",
            "https://b.example/a.mp4?X-Amz-Signature=2#t=3"
        ));
        assert!(same_source(
            "https://b.example/a.mp4",
            "https://b.example/a.mp4?token=1"
        ));
        assert!(!same_source(
            "https://b.example/a.mp4?s=1",
            "https://c.example/a.mp4?s=1"
        ));
        assert!(!same_source("https://b.example/a.mp4", "http://b.example/a.mp4"));
        // Only http(s) queries are signatures: a file name may hold a '?'.
        assert!(!same_source("file:///v/a?.mp4", "file:///v/a?b.mp4"));
        assert!(!same_source("youtube:abc", "youtube:abd"));
    }
}
