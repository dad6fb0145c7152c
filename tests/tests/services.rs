//! The coordinator and worker as real processes on 127.0.0.1.

use huginn_tests::{binary, start};
use std::process::Command;
use std::time::Duration;

fn start_coordinator() -> (huginn_tests::Running, String) {
    let mut cmd = Command::new(binary("huginn-coordinator"));
    cmd.args(["--listen", "127.0.0.1:0"]).env("HUGINN_LOG", "warn");
    let running = start(cmd);
    let addr = running
        .first_line
        .trim()
        .strip_prefix("huginn-coordinator listening on ")
        .unwrap_or_else(|| panic!("unexpected first line {:?}", running.first_line))
        .to_owned();
    (running, format!("http://{addr}"))
}

#[test]
fn a_worker_finds_the_coordinator_serving() {
    let (_coordinator, url) = start_coordinator();
    let out = Command::new(binary("huginn-worker"))
        .args(["--coordinator", &url, "--check", "--connect-timeout", "10"])
        .env("HUGINN_LOG", "warn")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("is serving"));
}

#[test]
fn a_worker_gives_up_on_a_missing_coordinator_with_a_clear_error() {
    let out = Command::new(binary("huginn-worker"))
        .args([
            "--coordinator",
            "http://127.0.0.1:9",
            "--check",
            "--connect-timeout",
            "1",
        ])
        .env("HUGINN_LOG", "warn")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("127.0.0.1:9") && err.contains("not serving"), "{err}");
}

#[test]
fn the_coordinator_stops_cleanly_on_sigterm() {
    let (mut coordinator, _) = start_coordinator();
    let status = coordinator
        .terminate(Duration::from_secs(10))
        .expect("exits within 10 s");
    assert!(status.success(), "{status:?}");
}

#[test]
fn the_coordinator_refuses_an_open_address_without_the_insecure_flag() {
    let out = Command::new(binary("huginn-coordinator"))
        .args(["--listen", "0.0.0.0:0"])
        .env("HUGINN_LOG", "warn")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("refusing to listen on 0.0.0.0"));
}

fn psql(database: &str, sql: &str) -> String {
    let out = Command::new("psql")
        .args(["-h", "127.0.0.1", "-U", "postgres", "-d", database, "-tAc", sql])
        .output()
        .expect("psql (postgresql-client)");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

#[test]
fn the_coordinator_migrates_the_database_at_start_up() {
    let name = format!("huginn_coord_{}", std::process::id());
    psql("postgres", &format!("DROP DATABASE IF EXISTS {name}"));
    psql("postgres", &format!("CREATE DATABASE {name}"));
    let mut cmd = Command::new(binary("huginn-coordinator"));
    cmd.args(["--listen", "127.0.0.1:0"])
        .env(
            "HUGINN_DATABASE_URL",
            format!("postgres://postgres@127.0.0.1:5432/{name}"),
        )
        .env("HUGINN_LOG", "warn");
    let mut running = start(cmd);
    assert!(running.first_line.contains("listening"), "{:?}", running.first_line);
    let tables = psql(
        &name,
        "SELECT string_agg(table_name, ',' ORDER BY table_name) FROM information_schema.tables
         WHERE table_schema = 'public' AND table_name IN ('jobs', 'videos', 'pairs', 'frame_pairs', 'attempts', 'frames')",
    );
    assert_eq!(tables, "attempts,frame_pairs,frames,jobs,pairs,videos");
    running.terminate(Duration::from_secs(10));
    drop(running);
    psql("postgres", &format!("DROP DATABASE {name} WITH (FORCE)"));
}
