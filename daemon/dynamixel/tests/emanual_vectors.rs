//! Every worked packet of the e-Manual's Protocol 2.0 page (shared/reference/dynamixel/
//! emanual-vectors.json, two CRC misprints corrected there) decodes and re-encodes byte for byte.

use dynamixel::instruction::{Instruction, PingReply};
use dynamixel::packet::{encode_status, BROADCAST_ID};
use dynamixel::status::{FastPart, FastReply};
use dynamixel::Decoder;

struct Vector {
    name: String,
    direction: String,
    bytes: Vec<u8>,
}

fn vectors() -> Vec<Vector> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/reference/dynamixel/emanual-vectors.json"
    );
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["vectors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| Vector {
            name: v["name"].as_str().unwrap().to_string(),
            direction: v["direction"].as_str().unwrap().to_string(),
            bytes: v["hex"]
                .as_str()
                .unwrap()
                .split_whitespace()
                .map(|h| u8::from_str_radix(h, 16).unwrap())
                .collect(),
        })
        .collect()
}

/// Decodes exactly one frame from the bytes and returns (id, instruction, params).
fn decode_one(v: &Vector) -> (u8, u8, Vec<u8>) {
    let mut d = Decoder::default();
    d.push(&v.bytes);
    let f = d
        .next_frame()
        .unwrap_or_else(|| panic!("{}: incomplete", v.name))
        .unwrap_or_else(|e| panic!("{}: {e}", v.name));
    let out = (f.id, f.instruction, f.params.to_vec());
    assert!(d.next_frame().is_none(), "{}: more than one frame", v.name);
    assert_eq!(d.pending(), 0, "{}: bytes left over", v.name);
    assert_eq!(d.skipped_bytes(), 0, "{}: bytes skipped", v.name);
    out
}

#[test]
fn every_vector_round_trips() {
    let all = vectors();
    assert!(all.len() >= 28, "only {} vectors", all.len());
    // The data lengths of the most recent Fast request, for its combined reply.
    let mut fast_lengths: Vec<usize> = Vec::new();
    for v in &all {
        let (id, inst, params) = decode_one(v);
        let mut re = Vec::new();
        match v.direction.as_str() {
            "instruction" => {
                let i = Instruction::decode(inst, &params)
                    .unwrap_or_else(|e| panic!("{}: {e}", v.name));
                match i {
                    Instruction::FastSyncRead(s) => {
                        fast_lengths = vec![s.length as usize; s.ids.len()]
                    }
                    Instruction::FastBulkRead(b) => {
                        fast_lengths = b.entries().map(|e| e.length as usize).collect()
                    }
                    _ => {}
                }
                assert_eq!(
                    i.is_broadcast_only(),
                    id == BROADCAST_ID && i.is_broadcast_only(),
                    "{}",
                    v.name
                );
                i.encode(id, &mut re);
            }
            "status" if id == BROADCAST_ID => {
                assert!(
                    FastReply::check_running_crcs(&v.bytes, &fast_lengths),
                    "{}: running CRCs",
                    v.name
                );
                let mut parts = Vec::new();
                FastReply::parts(&params, &fast_lengths, &mut |_, p| parts.push(p))
                    .unwrap_or_else(|| panic!("{}: lengths", v.name));
                let parts: Vec<FastPart> = parts;
                FastReply::encode(&parts, &mut re);
            }
            "status" => {
                assert_eq!(inst, 0x55);
                encode_status(id, dynamixel::ErrorByte(params[0]), &params[1..], &mut re);
            }
            d => panic!("{}: direction {d}", v.name),
        }
        assert_eq!(re, v.bytes, "{}: re-encoding differs", v.name);
    }
}

#[test]
fn decoded_meanings_match_the_manual() {
    let all = vectors();
    let get = |name: &str| all.iter().find(|v| v.name == name).unwrap();
    let (_, _, p) = decode_one(get("ping_unicast_id1_status"));
    let ping = PingReply::decode(&p[1..]).unwrap();
    assert_eq!((ping.model_number, ping.firmware_version), (1030, 38));
    assert_eq!(
        dynamixel::Model::from_model_number(ping.model_number),
        Some(dynamixel::Model::Xm430W210)
    );

    let (_, inst, p) = decode_one(get("read_present_position_instruction"));
    match Instruction::decode(inst, &p).unwrap() {
        Instruction::Read(r) => assert_eq!((r.address, r.length), (132, 4)),
        other => panic!("{other:?}"),
    }
    let (_, _, p) = decode_one(get("read_present_position_status"));
    assert_eq!(i32::from_le_bytes(p[1..5].try_into().unwrap()), 166);

    let (_, inst, p) = decode_one(get("sync_write_goal_position_instruction"));
    match Instruction::decode(inst, &p).unwrap() {
        Instruction::SyncWrite(s) => {
            let e: Vec<_> = s
                .entries()
                .map(|(id, d)| (id, u32::from_le_bytes(d.try_into().unwrap())))
                .collect();
            assert_eq!(e, [(1, 150), (2, 170)]);
        }
        other => panic!("{other:?}"),
    }
    let (_, inst, p) = decode_one(get("bulk_write_instruction"));
    match Instruction::decode(inst, &p).unwrap() {
        Instruction::BulkWrite(b) => {
            let e: Vec<_> = b.entries().map(|e| (e.id, e.address, e.data.to_vec())).collect();
            assert_eq!(e, [(1, 32, vec![0xA0, 0x00]), (2, 31, vec![0x50])]);
        }
        other => panic!("{other:?}"),
    }
    let (_, _, p) = decode_one(get("fast_bulk_read_status_combined"));
    let mut got = Vec::new();
    FastReply::parts(&p, &[4, 2, 1], &mut |_, part| got.push((part.id, part.data.to_vec())))
        .unwrap();
    assert_eq!(got, [(3, vec![0xA6, 0, 0, 0]), (7, vec![0xA5, 0x01]), (4, vec![0x1F])]);
}

#[test]
fn the_misprinted_crcs_are_refused() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/reference/dynamixel/emanual-vectors.json"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut n = 0;
    for v in json["vectors"].as_array().unwrap() {
        if let Some(hex) = v["hex_as_printed_in_emanual"].as_str() {
            let bytes: Vec<u8> =
                hex.split_whitespace().map(|h| u8::from_str_radix(h, 16).unwrap()).collect();
            let mut d = Decoder::default();
            d.push(&bytes);
            assert!(matches!(d.next_frame(), Some(Err(dynamixel::DecodeError::BadCrc { .. }))));
            n += 1;
        }
    }
    assert_eq!(n, 2);
}
