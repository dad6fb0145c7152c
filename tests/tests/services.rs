//! The coordinator and worker as real processes on 127.0.0.1.

use huginn_tests::{PostgresDatabase, RedisServer, binary, start_coordinator};
use std::process::Command;
use std::time::Duration;

#[test]
fn a_worker_finds_the_coordinator_serving() {
    let (redis, db) = (RedisServer::start(), PostgresDatabase::create("services"));
    let (_coordinator, url) = start_coordinator(&db.url(), &redis.url(), &[]);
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
    // One line, named by the binary, with the cause in words rather than a status's Debug form.
    assert!(
        err.starts_with("huginn-worker: ") && err.trim_end().lines().count() == 1,
        "{err}"
    );
    assert!(err.contains("Connection refused") && !err.contains("tonic::"), "{err}");
}

#[test]
fn the_coordinator_names_a_missing_database_without_its_password() {
    let (scheme, server) = huginn_tests::postgres_server()
        .split_once("://")
        .map(|(scheme, rest)| {
            (
                scheme.to_owned(),
                rest.rsplit_once('@').map_or(rest, |(_, host)| host).to_owned(),
            )
        })
        .unwrap();
    let url = format!("{scheme}://postgres:s3cr3t@{server}/huginn_no_such_database");
    let out = Command::new(binary("huginn-coordinator"))
        .args(["--listen", "127.0.0.1:0", "--database-url", &url])
        .env("HUGINN_LOG", "warn")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let named = format!("cannot connect to the database at {scheme}://postgres:…@{server}/huginn_no_such_database");
    assert!(err.starts_with("huginn-coordinator: ") && err.contains(&named), "{err}");
    assert!(!err.contains("s3cr3t"), "{err}");
}

#[test]
fn the_coordinator_stops_cleanly_on_sigterm() {
    let (redis, db) = (RedisServer::start(), PostgresDatabase::create("services"));
    let (mut coordinator, _) = start_coordinator(&db.url(), &redis.url(), &[]);
    let status = coordinator
        .terminate(Duration::from_secs(10))
        .expect("exits within 10 s");
    assert!(status.success(), "{status:?}");
}

#[test]
fn the_coordinator_refuses_an_open_address_without_the_insecure_flag() {
    let out = Command::new(binary("huginn-coordinator"))
        .args(["--listen", "0.0.0.0:0", "--database-url", "postgres://unused"])
        .env("HUGINN_LOG", "warn")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("refusing to listen on 0.0.0.0"));
}

#[test]
fn the_coordinator_migrates_the_database_at_start_up() {
    let (redis, db) = (RedisServer::start(), PostgresDatabase::create("services"));
    let (mut running, _) = start_coordinator(&db.url(), &redis.url(), &[]);
    let tables = db.query(
        "SELECT string_agg(table_name, ',' ORDER BY table_name) FROM information_schema.tables
         WHERE table_schema = 'public' AND table_name IN ('jobs', 'videos', 'pairs', 'frame_pairs', 'attempts', 'frames')",
    );
    assert_eq!(tables, "attempts,frame_pairs,frames,jobs,pairs,videos");
    running.terminate(Duration::from_secs(10));
}

#[test]
fn the_coordinator_names_an_unreachable_redis() {
    let db = PostgresDatabase::create("services");
    let out = Command::new(binary("huginn-coordinator"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--database-url",
            &db.url(),
            "--redis-url",
            "redis://:s3cr3t@127.0.0.1:9",
        ])
        .env("HUGINN_LOG", "warn")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    // Named without its password.
    assert!(
        err.contains("cannot connect to Redis at redis://:…@127.0.0.1:9"),
        "{err}"
    );
    assert!(!err.contains("s3cr3t"), "{err}");
}
