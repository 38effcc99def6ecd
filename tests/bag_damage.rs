//! Damaged and unusual bags: truncated MCAP, corrupt chunk, corrupt message, multi-file bags,
//! missing files, things that are not bags. Reading must report, not panic, and keep what is
//! readable.

mod bag_util;

use flow_docking::bag::decode::{CameraMessage, DecodeError, decode};
use flow_docking::bag::{Bag, BagError, Compression, RosbagWriter, WriteOptions, msgdefs};
use flow_docking::msgs::*;

const N: usize = 40;

fn write(dir: &std::path::Path, compression: Compression, t0: i64) {
    let mut w = RosbagWriter::create(dir, WriteOptions { compression, chunk_size: 4096 }).unwrap();
    w.add_topic("/cam/image", msgdefs::IMAGE, &[]).unwrap();
    for i in 0..N {
        let data: Vec<u8> = (0..32 * 24).map(|p| ((p * 31 + i * 17) % 256) as u8).collect();
        let t = t0 + i as i64 * 50_000_000;
        let img = Image {
            header: Header { stamp: Time::from_nanos(t), frame_id: "c".into() },
            height: 24,
            width: 32,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 32,
            data,
        };
        w.write_msg("/cam/image", t, &img).unwrap();
    }
    w.finish().unwrap();
}

fn mcap_path(dir: &std::path::Path) -> std::path::PathBuf {
    let name = dir.file_name().unwrap().to_string_lossy().to_string();
    dir.join(format!("{name}_0.mcap"))
}

#[test]
fn truncated_mcap_reads_the_readable_prefix() {
    let tmp = tempfile::tempdir().unwrap();
    for c in [Compression::None, Compression::Zstd] {
        let dir = tmp.path().join(format!("t{c:?}"));
        write(&dir, c, 1_000_000_000);
        let p = mcap_path(&dir);
        let len = std::fs::metadata(&p).unwrap().len();
        let f = std::fs::OpenOptions::new().write(true).open(&p).unwrap();
        f.set_len(len * 6 / 10).unwrap();
        drop(f);
        let bag = Bag::open(&dir).unwrap();
        assert_eq!(bag.topics().len(), 1);
        let mut it = bag.messages(&[]).unwrap();
        let msgs: Vec<_> = it.by_ref().collect();
        let st = it.stats();
        assert!(st.truncated, "{c:?}: truncation reported");
        assert!(msgs.len() >= N / 3 && msgs.len() < N, "{c:?}: kept {} of {N}", msgs.len());
        for (i, m) in msgs.iter().enumerate() {
            assert_eq!(m.log_time, 1_000_000_000 + i as i64 * 50_000_000);
            let CameraMessage::Image(img) = decode(m).unwrap() else { panic!() };
            assert_eq!(img.data[1], ((31 + i * 17) % 256) as u8);
        }
    }
}

#[test]
fn corrupt_compressed_chunk_is_skipped_and_counted() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("cz");
    write(&dir, Compression::Zstd, 0);
    let p = mcap_path(&dir);
    let mut bytes = std::fs::read(&p).unwrap();
    // the zstd frame magic of the 3rd chunk → garbage
    let magic = [0x28u8, 0xB5, 0x2F, 0xFD];
    let pos: Vec<usize> = bytes.windows(4).enumerate().filter(|(_, w)| *w == magic).map(|(i, _)| i).collect();
    assert!(pos.len() > 4, "several zstd chunks");
    for b in &mut bytes[pos[2]..pos[2] + 40] {
        *b ^= 0x5A;
    }
    std::fs::write(&p, &bytes).unwrap();
    let bag = Bag::open(&dir).unwrap();
    let mut it = bag.messages(&[]).unwrap();
    let n = it.by_ref().count();
    assert_eq!(it.stats().bad_chunks, 1);
    assert!(n < N && n >= N - 10, "lost one chunk only: {n}");
}

#[test]
fn corrupt_message_is_a_decode_error_others_decode() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("cm");
    write(&dir, Compression::None, 0);
    let p = mcap_path(&dir);
    let mut bytes = std::fs::read(&p).unwrap();
    // each message starts with CDR_LE header + stamp; break the 5th message's encapsulation and
    // give the 31st an absurd data length
    let hdr = [0u8, 1, 0, 0];
    let starts: Vec<usize> = bytes.windows(4).enumerate().filter(|(_, w)| *w == hdr).map(|(i, _)| i).collect();
    let msg_starts: Vec<usize> = starts.into_iter().filter(|&i| bytes.get(i + 4 + 8 + 4..i + 4 + 8 + 6) == Some(b"c\0")).collect();
    assert_eq!(msg_starts.len(), N);
    bytes[msg_starts[4] + 1] = 0x07;
    // body layout: stamp 0..8, frame_id len 8 + "c\0" 12..14, height 16, width 20,
    // encoding len 24 + "mono8\0" 28..34, is_bigendian 34, step 36, data length 40
    let s = msg_starts[30] + 4;
    bytes[s + 40..s + 44].copy_from_slice(&0x7fff_ffffu32.to_le_bytes());
    std::fs::write(&p, &bytes).unwrap();
    let bag = Bag::open(&dir).unwrap();
    let mut ok = 0;
    let mut errs = Vec::new();
    for m in bag.messages(&[]).unwrap() {
        match decode(&m) {
            Ok(_) => ok += 1,
            Err(e) => errs.push(e),
        }
    }
    assert_eq!(ok, N - 2);
    assert_eq!(errs.len(), 2);
    let mut it = bag.messages(&[]).unwrap();
    assert_eq!(it.by_ref().count(), N, "chunks with a bad CRC keep their messages");
    assert_eq!(it.stats().crc_mismatches, 2);
    assert!(errs.iter().any(|e| matches!(e, DecodeError::Cdr { source: flow_docking::bag::CdrError::Encapsulation(0, 7), .. })));
    assert!(errs.iter().all(|e| e.to_string().contains("/cam/image")));
}

#[test]
fn multi_file_bag_is_merged_in_time_order() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a");
    let b = tmp.path().join("b");
    write(&a, Compression::Zstd, 0);
    write(&b, Compression::None, 25_000_000); // interleaves with a
    std::fs::rename(mcap_path(&b), a.join("a_1.mcap")).unwrap();
    let meta = std::fs::read_to_string(a.join("metadata.yaml")).unwrap();
    let meta = meta.replace("relative_file_paths:\n  - a_0.mcap", "relative_file_paths:\n  - a_0.mcap\n  - a_1.mcap");
    assert!(meta.contains("a_1.mcap"), "{meta}");
    std::fs::write(a.join("metadata.yaml"), meta).unwrap();
    let bag = Bag::open(&a).unwrap();
    assert_eq!(bag.files.len(), 2);
    let t: Vec<i64> = bag.messages(&[]).unwrap().map(|m| m.log_time).collect();
    assert_eq!(t.len(), 2 * N);
    assert!(t.windows(2).all(|w| w[0] <= w[1]));
    assert_eq!(t[1] - t[0], 25_000_000);
    // a listed file missing: the others are still read
    std::fs::remove_file(a.join("a_0.mcap")).unwrap();
    assert_eq!(Bag::open(&a).unwrap().messages(&[]).unwrap().count(), N);
}

#[test]
fn directory_without_metadata_and_non_bags() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("m");
    write(&d, Compression::Lz4, 0);
    std::fs::remove_file(d.join("metadata.yaml")).unwrap();
    assert_eq!(Bag::open(&d).unwrap().messages(&[]).unwrap().count(), N);
    let junk = tmp.path().join("junk.mcap");
    std::fs::write(&junk, b"hello world, not a bag at all").unwrap();
    assert!(matches!(Bag::open(&junk), Err(BagError::NoFiles(_))));
    assert!(matches!(Bag::open(tmp.path().join("nope")), Err(BagError::NotABag(_))));
    let e = tmp.path().join("empty");
    std::fs::create_dir(&e).unwrap();
    assert!(Bag::open(&e).is_err());
    // bad metadata.yaml is a clear error
    let d2 = tmp.path().join("badmeta");
    write(&d2, Compression::None, 0);
    std::fs::write(d2.join("metadata.yaml"), "rosbag2_bagfile_information: [1, 2").unwrap();
    let err = Bag::open(&d2).unwrap_err().to_string();
    assert!(err.contains("metadata"), "{err}");
}

#[test]
fn corrupt_sqlite_row_is_a_decode_error() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("x.db3");
    std::fs::copy(bag_util::fixtures().join("bags/sqlite_rgb8/sqlite_rgb8.db3"), &p).unwrap();
    {
        let c = rusqlite::Connection::open(&p).unwrap();
        c.execute(
            "UPDATE messages SET data = x'00010000ffff' WHERE id = (SELECT MIN(m.id) FROM messages m JOIN topics t ON m.topic_id = t.id WHERE t.name = '/camera/image_raw')",
            [],
        )
        .unwrap();
    }
    let bag = Bag::open(&p).unwrap();
    let r: Vec<_> = bag.messages(&["/camera/image_raw".into()]).unwrap().map(|m| decode(&m).is_ok()).collect();
    assert_eq!(r, vec![false, true, true]);
}
