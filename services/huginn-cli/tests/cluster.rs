//! `huginn submit`, `status`, `watch`, `cancel`, `jobs`, `dead` and `retry` against a real
//! coordinator process, a private Redis and a fresh Postgres database.

use huginn_tests::{PostgresDatabase, RedisServer, start_coordinator};
use std::process::{Command, Output};

fn huginn(coordinator: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_huginn"))
        .args(args)
        .env("HUGINN_COORDINATOR", coordinator)
        .output()
        .expect("run huginn")
}

fn stdout(out: &Output) -> String {
    assert!(
        out.status.success(),
        "huginn failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn json(out: &Output) -> serde_json::Value {
    serde_json::from_str(stdout(out).trim()).expect("JSON on stdout")
}

/// A Parquet manifest with some of the 360-1M columns, written with the parquet crate.
fn write_parquet(path: &std::path::Path, rows: &[(&str, i64, i64, &str)]) {
    use parquet::data_type::{ByteArray, ByteArrayType, Int64Type};
    use parquet::file::writer::SerializedFileWriter;
    let schema = parquet::schema::parser::parse_message_type(
        "message video { REQUIRED BYTE_ARRAY id (UTF8); REQUIRED INT64 width; REQUIRED INT64 height; REQUIRED BYTE_ARRAY title (UTF8); }",
    )
    .unwrap();
    let file = std::fs::File::create(path).unwrap();
    let mut writer = SerializedFileWriter::new(file, std::sync::Arc::new(schema), Default::default()).unwrap();
    let mut group = writer.next_row_group().unwrap();
    let ids: Vec<ByteArray> = rows.iter().map(|r| ByteArray::from(r.0)).collect();
    let titles: Vec<ByteArray> = rows.iter().map(|r| ByteArray::from(r.3)).collect();
    let widths: Vec<i64> = rows.iter().map(|r| r.1).collect();
    let heights: Vec<i64> = rows.iter().map(|r| r.2).collect();
    let mut col = group.next_column().unwrap().unwrap();
    col.typed::<ByteArrayType>().write_batch(&ids, None, None).unwrap();
    col.close().unwrap();
    for values in [&widths, &heights] {
        let mut col = group.next_column().unwrap().unwrap();
        col.typed::<Int64Type>().write_batch(values, None, None).unwrap();
        col.close().unwrap();
    }
    let mut col = group.next_column().unwrap().unwrap();
    col.typed::<ByteArrayType>().write_batch(&titles, None, None).unwrap();
    col.close().unwrap();
    group.close().unwrap();
    writer.close().unwrap();
}

#[test]
fn manifests_are_submitted_with_only_their_360_rows_and_the_job_can_be_followed() {
    let (redis, db) = (RedisServer::start(), PostgresDatabase::create("cli"));
    let (_c, url) = start_coordinator(&db.url(), &redis.url(), &[]);
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("subset.csv");
    std::fs::write(
        &csv,
        "id,title,duration,categories,width,height,fps,aspect_ratio,view_count\n\
         aaaaaaaaaaa,Harbour walk,600.5,['Travel & Events'],3840,1920,30,2.0,1200\n\
         bbbbbbbbbbb,Stereo dive,300,['Sports'],3840,3840,30,1.0,50\n\
         ccccccccccc,Flat vlog,120,['People & Blogs'],1920,1080,25,1.78,7\n",
    )
    .unwrap();
    let jsonl = dir.path().join("more.jsonl");
    std::fs::write(
        &jsonl,
        "{\"id\": \"ddddddddddd\", \"width\": 5760, \"height\": 2880, \"is_live\": false}\n\
         {\"id\": \"eeeeeeeeeee\", \"width\": 4096, \"height\": 2048, \"is_live\": true}\n",
    )
    .unwrap();
    let parquet = dir.path().join("more.parquet");
    write_parquet(
        &parquet,
        &[
            ("fffffffffff", 3840, 1920, "Forest"),
            ("ggggggggggg", 2880, 1920, "Cube map"),
        ],
    );
    let video = dir.path().join("local.mp4");
    std::fs::write(&video, b"not decoded by the coordinator").unwrap();

    let out = huginn(
        &url,
        &[
            "submit",
            csv.to_str().unwrap(),
            jsonl.to_str().unwrap(),
            parquet.to_str().unwrap(),
            video.to_str().unwrap(),
            "hhhhhhhhhhh",
            "--key",
            "first",
            "--rate",
            "2",
        ],
    );
    let said = stdout(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("5 videos submitted"), "{said}");
    assert!(err.contains("dropped 4 rows"), "{err}");
    for reason in [
        "1.00 is not 2:1",
        "1.78",
        "1.50 is not 2:1 equirectangular (cube map)",
        "a live stream",
    ] {
        assert!(err.contains(reason), "{reason} missing from {err}");
    }
    assert_eq!(
        db.query("SELECT string_agg(id || '=' || source_uri, ' ' ORDER BY id) FROM videos WHERE id <> 'local.mp4'"),
        "aaaaaaaaaaa=youtube:aaaaaaaaaaa ddddddddddd=youtube:ddddddddddd fffffffffff=youtube:fffffffffff hhhhhhhhhhh=youtube:hhhhhhhhhhh"
    );
    assert!(
        db.query("SELECT source_uri FROM videos WHERE id = 'local.mp4'")
            .starts_with("file:///")
    );
    assert_eq!(
        db.query(
            "SELECT title, category, width, duration_s, metadata->>'view_count' FROM videos WHERE id = 'aaaaaaaaaaa'"
        ),
        "Harbour walk|Travel & Events|3840|600.5|1200"
    );
    // The whole parameter set, flags applied, is the job's.
    assert_eq!(db.query("SELECT parameters->>'rate_fps' FROM parameter_sets"), "2.0");

    // Repeating with the same key and settings adds nothing; with other settings it is
    // refused, naming them, since they would be dropped unseen.
    let again = stdout(&huginn(
        &url,
        &["submit", csv.to_str().unwrap(), "--key", "first", "--rate", "2"],
    ));
    assert!(
        again.contains("already exists") && again.contains("nothing new submitted"),
        "{again}"
    );
    let changed = huginn(&url, &["submit", csv.to_str().unwrap(), "--key", "first"]);
    assert!(!changed.status.success(), "{}", stdout(&changed));
    let err = String::from_utf8_lossy(&changed.stderr);
    assert!(
        err.contains("idempotency key \"first\" names job") && err.contains("rate_fps 2.0 in the job, 1.0 here"),
        "{err}"
    );
    assert_eq!(db.query("SELECT count(*) FROM jobs"), "1");

    let job_id = db.query("SELECT id FROM jobs");
    let status = json(&huginn(&url, &["status", &job_id, "--json"]));
    assert_eq!(status["state"], "active");
    assert_eq!(status["videos"]["queued"], 5);
    let listed = stdout(&huginn(&url, &["jobs"]));
    assert!(listed.contains(&job_id) && listed.contains("active"), "{listed}");

    let cancelled = json(&huginn(&url, &["cancel", &job_id, "--json"]));
    assert_eq!(cancelled["state"], "cancelled");
    assert_eq!(cancelled["videos"]["cancelled"], 5);
    // Watching a cancelled job ends at once.
    let watched = stdout(&huginn(&url, &["watch", &job_id]));
    assert!(watched.contains("cancelled"), "{watched}");
}

#[test]
fn errors_name_what_is_wrong_and_store_nothing() {
    let (redis, db) = (RedisServer::start(), PostgresDatabase::create("cli"));
    let (_c, url) = start_coordinator(&db.url(), &redis.url(), &[]);
    let out = huginn(&url, &["submit", "no-such-thing.mp4"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no-such-thing.mp4: not a file"));
    let out = huginn(&url, &["submit", "abcdefghijk", "--priority", "500"]);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    // Refused before connecting, by the range the coordinator takes (which checks it too).
    assert!(
        !out.status.success() && err.contains("'500' for '--priority") && err.contains("-100 (last) to 100 (first)"),
        "{err}"
    );
    let out = huginn(&url, &["submit", "abcdefghijk", "--rate", "-1"]);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success() && err.contains("--rate -1: rate_fps -1 must be"),
        "{err}"
    );
    let out = huginn(&url, &["status", "42"]);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success() && err.contains("job 42 does not exist"), "{err}");
    assert_eq!(err.matches("job 42").count(), 1, "{err}");
    let out = huginn("http://127.0.0.1:9", &["status", "1"]);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        err.contains("cannot reach the coordinator at http://127.0.0.1:9"),
        "{err}"
    );
    // Each cause once: the connect error wraps one of the same message.
    let causes: Vec<&str> = err.trim_end().split(": ").collect();
    assert!(causes.windows(2).all(|w| w[0] != w[1]), "{err}");
    assert_eq!(db.query("SELECT count(*) FROM jobs"), "0");
    // Two files of one name are one id: the second is refused, naming both, and the first
    // is left as it was.
    let dir = tempfile::tempdir().unwrap();
    let clip = |sub: &str| {
        let path = dir.path().join(sub).join("clip.mp4");
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, b"not decoded by the coordinator").unwrap();
        path.to_str().unwrap().to_owned()
    };
    let (first, second) = (clip("a"), clip("b"));
    assert!(huginn(&url, &["submit", &first]).status.success());
    let out = huginn(&url, &["submit", &second]);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success()
            && err.contains("/a/clip.mp4")
            && err.contains("/b/clip.mp4")
            && err.contains("AlreadyExists"),
        "{err}"
    );
    assert_eq!(db.query("SELECT count(*) FROM jobs"), "1");
    assert!(db.query("SELECT source_uri FROM videos").ends_with("/a/clip.mp4"));
    assert!(stdout(&huginn(&url, &["dead"])).contains("no dead or failed videos"));
    // A named video that is neither dead nor failed is said to be left as it is.
    let said = stdout(&huginn(&url, &["retry", "clip.mp4"]));
    assert!(
        said.contains("0 videos queued again; left as it is, not dead or failed (or of a cancelled job): clip.mp4"),
        "{said}"
    );
    let out = huginn(&url, &["retry"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--job JOB, or --all"));
}
