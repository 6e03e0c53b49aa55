//! The binary a user builds (`cargo build --release`, `make build`) has no test hook: no
//! environment variable makes its writes fail. `make test` runs this against that binary
//! before it builds the test one with `--features fault-injection`.
#![cfg(not(feature = "fault-injection"))]

mod common;

#[test]
fn the_release_binary_has_no_write_failure_hook() {
    let bin = std::fs::read(common::bin()).unwrap();
    let name = b"RADARMOSEVE_FAIL_WRITE";
    assert!(!bin.windows(name.len()).any(|w| w == name), "the hook's variable is in {}", common::bin().display());
    // And setting it changes nothing: the atomic write of a saved config succeeds.
    let dir = common::tmpdir("release-binary");
    let saved = dir.join("saved.yaml");
    let o = std::process::Command::new(common::bin())
        .args(["config", "--config", concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml"), "--save"])
        .arg(&saved)
        .env("RADARMOSEVE_FAIL_WRITE", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(saved.exists(), "the config was saved");
}
