//! Shared helpers of the bag tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn manifest() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn fixtures() -> PathBuf {
    manifest().join("tests/fixtures")
}

/// The Python with `rosbags` installed (tests/run.sh sets FLOW_DOCKING_PYTHON to tests/.venv).
/// Missing Python is a test failure, not a silent skip: the interop checks are the point.
pub fn python() -> PathBuf {
    let candidates = [
        std::env::var_os("FLOW_DOCKING_PYTHON").map(PathBuf::from),
        Some(manifest().join("tests/.venv/bin/python")),
    ];
    for c in candidates.into_iter().flatten() {
        if c.exists() && Command::new(&c).args(["-c", "import rosbags"]).status().is_ok_and(|s| s.success()) {
            return c;
        }
    }
    panic!("no Python with `rosbags`: run `bash tests/run.sh` (it creates tests/.venv) or set FLOW_DOCKING_PYTHON");
}

/// Reads `bag` with the Python rosbags library (tests/fixtures/rosbags_dump.py) → JSON.
pub fn rosbags_dump(bag: &Path) -> serde_json::Value {
    let out = Command::new(python())
        .arg(fixtures().join("rosbags_dump.py"))
        .arg(bag)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "rosbags could not read {}:\n{}",
        bag.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("json")
}

pub fn md5_hex(data: &[u8]) -> String {
    // Small MD5 (RFC 1321) so the tests can compare payloads with Python's hashlib.
    let s: [u32; 64] = [
        7, 12, 17, 22, 7, 12, 17, 22, 7, 12, 17, 22, 7, 12, 17, 22, 5, 9, 14, 20, 5, 9, 14, 20, 5, 9, 14, 20, 5, 9,
        14, 20, 4, 11, 16, 23, 4, 11, 16, 23, 4, 11, 16, 23, 4, 11, 16, 23, 6, 10, 15, 21, 6, 10, 15, 21, 6, 10, 15,
        21, 6, 10, 15, 21,
    ];
    let k: Vec<u32> = (0..64).map(|i| ((i as f64 + 1.0).sin().abs() * 4294967296.0) as u32).collect();
    let (mut a0, mut b0, mut c0, mut d0) = (0x67452301u32, 0xefcdab89u32, 0x98badcfeu32, 0x10325476u32);
    let mut msg = data.to_vec();
    let bitlen = (data.len() as u64).wrapping_mul(8);
    msg.push(0x80);
    while msg.len() % 64 != 56 {
        msg.push(0);
    }
    msg.extend_from_slice(&bitlen.to_le_bytes());
    for chunk in msg.chunks(64) {
        let m: Vec<u32> = chunk.chunks(4).map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]])).collect();
        let (mut a, mut b, mut c, mut d) = (a0, b0, c0, d0);
        for i in 0..64 {
            let (f, g) = match i / 16 {
                0 => ((b & c) | (!b & d), i),
                1 => ((d & b) | (!d & c), (5 * i + 1) % 16),
                2 => (b ^ c ^ d, (3 * i + 5) % 16),
                _ => (c ^ (b | !d), (7 * i) % 16),
            };
            let f = f.wrapping_add(a).wrapping_add(k[i]).wrapping_add(m[g]);
            a = d;
            d = c;
            c = b;
            b = b.wrapping_add(f.rotate_left(s[i]));
        }
        a0 = a0.wrapping_add(a);
        b0 = b0.wrapping_add(b);
        c0 = c0.wrapping_add(c);
        d0 = d0.wrapping_add(d);
    }
    [a0, b0, c0, d0].iter().flat_map(|x| x.to_le_bytes()).map(|b| format!("{b:02x}")).collect()
}
