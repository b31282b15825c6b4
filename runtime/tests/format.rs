//! The weights format: golden bytes, and one specific error for each kind of bad file.
//!
//! Regenerate the golden file after an intended format change with
//! `APS_BLESS=1 cargo test -p aps-runtime --test format` (and bump `FORMAT_VERSION`).

mod common;

use common::{bless, golden_path, tiny_bytes, tiny_spec};
use runtime::format::{
    self, parse, reseal, write_raw, Crc32, Header, ModelSpec, NumericKind, QuantizeOptions, Shape,
    TensorEntry, TensorId, FORMAT_VERSION, MAGIC,
};
use runtime::{Dim, LoadError, Policy, WriteError};

/// The postcard header of the tiny model, byte by byte: kind 0 (f32), d_o 2, 3 actions,
/// 2 agents, d_h 2, d_e 2, the three flags, 12 table entries of (id, rows, cols).
const TINY_HEADER: [u8; 46] = [
    0, 2, 3, 2, 2, 2, 1, 1, 1, 12, //
    0, 2, 2, 1, 2, 1, 2, 2, 2, 3, 2, 1, // encoder
    4, 2, 9, 5, 2, 1, // fc1: d_x = 2 + 3 + 2 + 2
    6, 6, 2, 7, 6, 1, 8, 6, 2, 9, 6, 1, // GRU
    10, 3, 2, 11, 3, 1, // fc2
];

#[test]
fn golden_bytes_pin_the_format() {
    let bytes = tiny_bytes();
    let path = golden_path("tiny_v1.bin");
    if bless() {
        std::fs::write(&path, &bytes).unwrap();
    }
    let golden = std::fs::read(&path).expect("golden file (APS_BLESS=1 regenerates it)");
    assert_eq!(
        bytes, golden,
        "format changed: bump FORMAT_VERSION and re-bless"
    );

    // The preamble and header, field by field.
    assert_eq!(&bytes[0..4], b"APSW");
    assert_eq!(&bytes[4..6], &1u16.to_le_bytes());
    assert_eq!(&bytes[6..8], &46u16.to_le_bytes());
    assert_eq!(&bytes[8..12], &372u32.to_le_bytes());
    assert_eq!(&bytes[16..62], &TINY_HEADER);
    assert_eq!(
        &bytes[62..64],
        &[0, 0],
        "padding to the 16-byte-aligned tensor section"
    );
    // First weight: ((0 % 17) - 8) / 16 = -0.5, little endian.
    assert_eq!(&bytes[64..68], &(-0.5f32).to_le_bytes());
    assert_eq!(bytes.len(), 64 + 77 * 4);
}

#[test]
fn crc32_matches_the_standard_check_value() {
    let mut crc = Crc32::new();
    crc.update(b"123456789");
    assert_eq!(crc.finish(), 0xCBF4_3926);
}

#[test]
fn golden_file_loads_with_its_spec() {
    let bytes = std::fs::read(golden_path("tiny_v1.bin")).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    assert_eq!(*policy.spec(), tiny_spec());
    assert_eq!(policy.weight_bytes(), 77 * 4);
}

#[test]
fn every_truncation_is_reported_as_truncated() {
    let bytes = tiny_bytes();
    for n in 0..bytes.len() {
        let needed = if n < 16 { 16 } else { bytes.len() };
        assert_eq!(
            parse(&bytes[..n]).unwrap_err(),
            LoadError::Truncated {
                needed,
                available: n
            },
            "prefix of {n} bytes"
        );
    }
}

#[test]
fn trailing_bytes_are_refused() {
    let mut bytes = tiny_bytes();
    bytes.push(0);
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::TrailingBytes {
            expected: 372,
            actual: 373
        }
    );
}

#[test]
fn every_single_bit_flip_gives_the_error_of_its_field() {
    let bytes = tiny_bytes();
    let mut flips = 0;
    for byte in 0..bytes.len() {
        for bit in 0..8 {
            let mut b = bytes.clone();
            b[byte] ^= 1 << bit;
            let err = parse(&b).unwrap_err();
            let ok = match byte {
                0..=3 => matches!(err, LoadError::BadMagic { .. }),
                4..=5 => matches!(err, LoadError::UnsupportedVersion { supported: 1, .. }),
                8..=11 => matches!(
                    err,
                    LoadError::Truncated { .. } | LoadError::TrailingBytes { .. }
                ),
                _ => matches!(err, LoadError::BadChecksum { .. }),
            };
            assert!(ok, "byte {byte} bit {bit}: {err:?}");
            flips += 1;
        }
    }
    assert_eq!(flips, 372 * 8);
}

#[test]
fn bad_magic_reports_what_it_found() {
    let mut bytes = tiny_bytes();
    bytes[..4].copy_from_slice(b"ONNX");
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::BadMagic { found: *b"ONNX" }
    );
    assert_eq!(MAGIC, *b"APSW");
}

#[test]
fn wrong_version_reports_found_and_supported() {
    let mut bytes = tiny_bytes();
    bytes[4..6].copy_from_slice(&2u16.to_le_bytes());
    reseal(&mut bytes);
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::UnsupportedVersion {
            found: 2,
            supported: FORMAT_VERSION
        }
    );
}

#[test]
fn bad_checksum_reports_both_values() {
    let mut bytes = tiny_bytes();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x80;
    let LoadError::BadChecksum { stored, computed } = parse(&bytes).unwrap_err() else {
        panic!("expected BadChecksum");
    };
    assert_eq!(
        stored,
        u32::from_le_bytes(bytes[12..16].try_into().unwrap())
    );
    assert_ne!(stored, computed);
}

fn tiny_header() -> Header {
    tiny_spec().header()
}

fn tiny_data(extra: isize) -> Vec<f32> {
    let n = (77 + extra) as usize;
    (0..n).map(|k| k as f32 / 100.0).collect()
}

#[test]
fn a_tensor_of_the_wrong_shape_is_a_shape_mismatch() {
    let mut header = tiny_header();
    header.tensors[4].cols = 10; // fc1 one column too wide
    let bytes = write_raw(&header, &tiny_data(2)).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::ShapeMismatch {
            tensor: TensorId::Fc1Weight,
            expected: Shape { rows: 2, cols: 9 },
            actual: Shape { rows: 2, cols: 10 },
        }
    );
}

#[test]
fn dimensions_that_disagree_with_the_tensors_are_a_shape_mismatch() {
    let mut header = tiny_header();
    header.d_e = 3; // the tensors were made for d_e = 2
    let bytes = write_raw(&header, &tiny_data(0)).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::ShapeMismatch {
            tensor: TensorId::InputEncoderWeight,
            expected: Shape { rows: 3, cols: 2 },
            actual: Shape { rows: 2, cols: 2 },
        }
    );
}

#[test]
fn a_missing_or_extra_tensor_is_unexpected() {
    let mut header = tiny_header();
    header.tensors.remove(0);
    let bytes = write_raw(&header, &tiny_data(-4)).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::UnexpectedTensor {
            index: 0,
            expected: Some(TensorId::InputEncoderWeight),
            found: Some(1),
        }
    );

    let mut header = tiny_header();
    header
        .tensors
        .push(TensorEntry {
            id: 11,
            rows: 3,
            cols: 1,
        })
        .unwrap();
    let bytes = write_raw(&header, &tiny_data(3)).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::UnexpectedTensor {
            index: 12,
            expected: None,
            found: Some(11),
        }
    );

    let mut header = tiny_header();
    header.tensors.truncate(11);
    let bytes = write_raw(&header, &tiny_data(-3)).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::UnexpectedTensor {
            index: 11,
            expected: Some(TensorId::Fc2Bias),
            found: None,
        }
    );
}

#[test]
fn a_tensor_section_of_the_wrong_size_is_a_size_mismatch() {
    let bytes = write_raw(&tiny_header(), &tiny_data(-1)).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::SizeMismatch {
            expected: 372,
            actual: 368
        }
    );
}

#[test]
fn an_unknown_numeric_kind_is_refused() {
    let mut header = tiny_header();
    // 0 = f32, 1 = int8, 2 = int8 compact and 3 = int8 interleaved are the known kinds
    header.numeric_kind = 4;
    let bytes = write_raw(&header, &tiny_data(0)).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::UnsupportedNumericKind { found: 4 }
    );
}

#[test]
fn zero_or_huge_dimensions_are_invalid() {
    let mut header = tiny_header();
    header.n_actions = 0;
    let bytes = write_raw(&header, &tiny_data(0)).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::InvalidDimension {
            dim: Dim::Actions,
            value: 0
        }
    );
    let mut header = tiny_header();
    header.d_h = u32::MAX;
    let bytes = write_raw(&header, &tiny_data(0)).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::InvalidDimension {
            dim: Dim::Hidden,
            value: u32::MAX
        }
    );
}

#[test]
fn a_non_finite_weight_is_refused() {
    let mut bytes = tiny_bytes();
    // fc1 weight starts after 12 encoder parameters; its element 3:
    let at = 64 + (12 + 3) * 4;
    bytes[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    reseal(&mut bytes);
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::NonFiniteWeight {
            tensor: TensorId::Fc1Weight,
            index: 3
        }
    );
}

#[test]
fn an_undecodable_header_is_malformed() {
    // Header length cut short: postcard runs out of bytes.
    let mut bytes = tiny_bytes();
    bytes[6..8].copy_from_slice(&20u16.to_le_bytes());
    reseal(&mut bytes);
    assert_eq!(parse(&bytes).unwrap_err(), LoadError::MalformedHeader);
    // A bool that is neither 0 nor 1.
    let mut bytes = tiny_bytes();
    bytes[16 + 6] = 2;
    reseal(&mut bytes);
    assert_eq!(parse(&bytes).unwrap_err(), LoadError::MalformedHeader);
    // More table entries than MAX_TENSORS.
    let mut bytes = tiny_bytes();
    bytes[16 + 9] = 17;
    reseal(&mut bytes);
    assert_eq!(parse(&bytes).unwrap_err(), LoadError::MalformedHeader);
}

#[test]
fn the_writer_checks_what_it_writes() {
    let spec = tiny_spec();
    let mut tensors = common::tiny_tensors();
    tensors[4].1.pop();
    assert_eq!(
        runtime::testing::write_tensors(&spec, &tensors).unwrap_err(),
        WriteError::Length {
            tensor: TensorId::Fc1Weight,
            expected: 18,
            actual: 17
        }
    );
    let mut tensors = common::tiny_tensors();
    tensors[0].1[1] = f32::INFINITY;
    assert_eq!(
        runtime::testing::write_tensors(&spec, &tensors).unwrap_err(),
        WriteError::NonFinite {
            tensor: TensorId::InputEncoderWeight,
            index: 1
        }
    );
    let mut bad = spec;
    bad.d_h = 0;
    assert!(matches!(
        runtime::testing::write_tensors(&bad, &common::tiny_tensors()),
        Err(WriteError::Spec(LoadError::InvalidDimension {
            dim: Dim::Hidden,
            ..
        }))
    ));
}

#[test]
fn spec_counts_parameters_and_macs() {
    let spec = common::spec(75, 8, 3, 64, 64);
    // encoder 64·75 + 64·64, fc1 over o and l 64·(75 + 64), GRU 2·3·64·64, fc2 8·64
    assert_eq!(spec.macs_per_decision(), 4800 + 4096 + 8896 + 24576 + 512);
    let params =
        (64 * 75 + 64) + (64 * 64 + 64) + (64 * 150 + 64) + 2 * (192 * 64 + 192) + (8 * 64 + 8);
    assert_eq!(spec.parameter_count(), params);
    assert_eq!(format::PREAMBLE_LEN, 16);
}

#[test]
fn counts_of_hand_built_invalid_specs_saturate_instead_of_overflowing() {
    let huge = common::spec(u32::MAX, u32::MAX, u32::MAX, u32::MAX, u32::MAX);
    assert!(huge.validate().is_err());
    assert_eq!(huge.macs_per_decision(), u64::MAX);
    assert_eq!(huge.parameter_count(), u64::MAX);
    assert!(huge.tensor_table().len() == 12);
}

// ---- numeric kind 1 (int8) ----

fn tiny_int8_bytes() -> Vec<u8> {
    format::quantize_int8_file(&tiny_bytes(), &Default::default()).unwrap()
}

/// Byte offset of each tensor of the tiny int8 file (table order) and its length.
fn tiny_int8_layout() -> Vec<(TensorId, usize, usize)> {
    let spec = ModelSpec {
        numeric_kind: NumericKind::Int8,
        ..tiny_spec()
    };
    let mut at = 64;
    spec.tensor_table()
        .iter()
        .map(|&(id, shape)| {
            let len = NumericKind::Int8.tensor_bytes(id, shape) as usize;
            at += len;
            (id, at - len, len)
        })
        .collect()
}

#[test]
fn golden_bytes_pin_the_int8_format() {
    let bytes = tiny_int8_bytes();
    let path = golden_path("tiny_v1_int8.bin");
    if bless() {
        std::fs::write(&path, &bytes).unwrap();
    }
    let golden = std::fs::read(&path).expect("golden file (APS_BLESS=1 regenerates it)");
    assert_eq!(bytes, golden, "int8 format changed: re-bless deliberately");

    // Same preamble layout, format version 1, header identical but for the kind byte.
    assert_eq!(&bytes[4..6], &1u16.to_le_bytes());
    assert_eq!(&bytes[6..8], &46u16.to_le_bytes());
    assert_eq!(bytes[16], 1, "numeric kind 1");
    assert_eq!(&bytes[17..62], &TINY_HEADER[1..]);
    // f_ξ weight [2][2]: 2 pairs (m, shift), then 2 rows of 2 i8 padded to 4 bytes.
    let layout = tiny_int8_layout();
    assert_eq!(layout[0], (TensorId::InputEncoderWeight, 64, 2 * 8 + 2 * 4));
    // Row 0 of f_ξ is [-0.5, -0.4375]: scale 0.5/127, q = [-127, -111]; padding zero.
    assert_eq!(&bytes[80..84], &[(-127i8) as u8, (-111i8) as u8, 0, 0]);
    // Its multiplier: M = (0.5/127) · 2^0 = 0.0039370… = 0.50394 · 2^-7 → shift 38.
    let m = i32::from_le_bytes(bytes[64..68].try_into().unwrap());
    let shift = i32::from_le_bytes(bytes[68..72].try_into().unwrap());
    assert_eq!(shift, 38);
    assert_eq!(m, (0.5f64 / 127.0 * 2f64.powi(38)).round() as i32);
    // f_ξ bias [2] follows as i32 Q.12: parameters 4, 5 = -0.25, -0.1875.
    assert_eq!(layout[1], (TensorId::InputEncoderBias, 88, 8));
    assert_eq!(&bytes[88..92], &(-1024i32).to_le_bytes());
    assert_eq!(&bytes[92..96], &(-768i32).to_le_bytes());
    // W_hh (id 8) is i16: [6][2] → 6 pairs + 6 rows of 4 bytes.
    let hh = layout
        .iter()
        .find(|l| l.0 == TensorId::GruWeightHh)
        .unwrap();
    assert_eq!(hh.2, 6 * 8 + 6 * 4);
    assert_eq!(bytes.len(), layout.last().map(|l| l.1 + l.2).unwrap());
    let policy = Policy::from_bytes(&bytes).unwrap();
    assert_eq!(policy.numeric_kind(), NumericKind::Int8);
    assert_eq!(policy.weight_bytes() as usize, bytes.len() - 64);
}

#[test]
fn every_truncation_and_bit_flip_of_the_int8_file_is_refused() {
    let bytes = tiny_int8_bytes();
    for n in 0..bytes.len() {
        assert!(matches!(
            parse(&bytes[..n]).unwrap_err(),
            LoadError::Truncated { .. }
        ));
    }
    for byte in 0..bytes.len() {
        for bit in 0..8 {
            let mut b = bytes.clone();
            b[byte] ^= 1 << bit;
            assert!(parse(&b).is_err(), "byte {byte} bit {bit}");
        }
    }
}

/// Patches a sealed int8 file and reseals it, so the check after the checksum sees the patch.
fn patched(at: usize, value: &[u8]) -> Vec<u8> {
    let mut b = tiny_int8_bytes();
    b[at..at + value.len()].copy_from_slice(value);
    reseal(&mut b);
    b
}

#[test]
fn bad_requantisation_pairs_and_padding_are_refused() {
    let bad = LoadError::InvalidQuantization {
        tensor: TensorId::InputEncoderWeight,
        row: 1,
    };
    // Row 1's pair is at 72..80: a negative multiplier, shift 0, shift 63.
    assert_eq!(
        parse(&patched(72, &(-1i32).to_le_bytes())).unwrap_err(),
        bad
    );
    assert_eq!(parse(&patched(76, &0i32.to_le_bytes())).unwrap_err(), bad);
    assert_eq!(parse(&patched(76, &63i32.to_le_bytes())).unwrap_err(), bad);
    // Row 1's padding (bytes 86, 87).
    assert_eq!(parse(&patched(87, &[1])).unwrap_err(), bad);
    // A weight byte itself may be anything (-128 included).
    assert!(parse(&patched(84, &[0x80])).is_ok());
}

/// Numeric kind 3 stores each weight tensor's rows in quads: the tiny model's `f_ξ` (2 × 2)
/// becomes its 16 pair bytes, then one quad of 16 bytes whose rows 2 and 3 and columns 2 and
/// 3 are padding holding the value 0 (low bytes 0x80, high bytes 0x00); any other padding
/// byte is refused, naming the quad's first row, and a weight byte may be anything.
#[cfg(feature = "int8-quads")]
#[test]
fn row_quads_hold_their_padding_as_the_value_zero() {
    let bytes = format::quantize_int8_file(&tiny_bytes(), &QuantizeOptions::INTERLEAVED).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    assert_eq!(policy.numeric_kind(), NumericKind::Int8Interleaved);
    let f_xi = NumericKind::Int8Interleaved
        .tensor_bytes(TensorId::InputEncoderWeight, Shape { rows: 2, cols: 2 });
    assert_eq!(f_xi, 2 * 8 + 16);
    // The quad: 80..84 word A of columns 0, 1 (rows 0, 1), 84..88 word B (rows 2, 3: padding),
    // 88..96 columns 2, 3 (padding).
    assert_eq!(
        &bytes[84..96],
        &[0x80, 0, 0x80, 0, 0x80, 0, 0x80, 0, 0x80, 0, 0x80, 0]
    );
    let lows_and_highs = [bytes[80] ^ 0x80, bytes[81], bytes[82] ^ 0x80, bytes[83]];
    let row_major = tiny_int8_bytes();
    // Row-major kind 1 stores row 0 at 80..82 and row 1 at 84..86 (the same levels).
    assert_eq!(
        lows_and_highs,
        [row_major[80], row_major[84], row_major[81], row_major[85]]
    );
    let patched = |at: usize, v: u8| {
        let mut b = bytes.clone();
        b[at] = v;
        reseal(&mut b);
        b
    };
    let bad = LoadError::InvalidQuantization {
        tensor: TensorId::InputEncoderWeight,
        row: 0,
    };
    assert_eq!(parse(&patched(85, 1)).unwrap_err(), bad);
    assert_eq!(parse(&patched(84, 0)).unwrap_err(), bad);
    assert_eq!(parse(&patched(95, 0x80)).unwrap_err(), bad);
    for v in [0x00, 0x7f, 0x80, 0xff] {
        assert!(parse(&patched(80, v)).is_ok());
        assert!(parse(&patched(83, v)).is_ok());
    }
}

/// A build without the feature `int8-quads` (firmware whose weights are row-major) refuses a
/// kind-3 file by its kind, before anything else is read. CI runs this file once with
/// `--no-default-features --features std,int8-rows`.
#[cfg(not(feature = "int8-quads"))]
#[test]
fn a_kind_left_out_of_the_build_is_refused() {
    let bytes = format::quantize_int8_file(&tiny_bytes(), &QuantizeOptions::INTERLEAVED).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::UnsupportedNumericKind { found: 3 }
    );
    assert!(matches!(
        Policy::from_bytes(&bytes),
        Err(LoadError::UnsupportedNumericKind { found: 3 })
    ));
    // The kinds it was built for still load.
    assert!(Policy::from_bytes(&tiny_int8_bytes()).is_ok());
}

#[test]
fn int8_layers_wider_than_the_accumulator_bound_are_refused() {
    let spec = ModelSpec {
        obs_dim: 600,
        ..tiny_spec()
    };
    let f32_file = runtime::testing::random_model(&spec, 1).unwrap();
    assert_eq!(
        format::quantize_int8_file(&f32_file, &Default::default()).unwrap_err(),
        WriteError::Spec(LoadError::IntegerRange {
            tensor: TensorId::InputEncoderWeight,
            cols: 600,
            max: 511
        })
    );
    // A hand-made file with such a layer: sizes right, so the range check is what refuses it.
    let int_spec = ModelSpec {
        numeric_kind: NumericKind::Int8,
        ..spec
    };
    let size: u64 = int_spec
        .tensor_table()
        .iter()
        .map(|&(id, s)| NumericKind::Int8.tensor_bytes(id, s))
        .sum();
    let mut data = vec![0u8; size as usize];
    for pair in data[..2 * 8].chunks_exact_mut(8) {
        pair[4] = 31; // shift 31 for every f_ξ row
    }
    let bytes = format::write_raw_bytes(&int_spec.header(), &data).unwrap();
    assert_eq!(
        parse(&bytes).unwrap_err(),
        LoadError::IntegerRange {
            tensor: TensorId::InputEncoderWeight,
            cols: 600,
            max: 511
        }
    );
}

#[test]
fn a_quantised_bias_out_of_range_is_refused() {
    let mut tensors = common::tiny_tensors();
    tensors[1].1[0] = 1.0e6; // f_ξ bias · 4096 > 2^31
    let f32_file = runtime::testing::write_tensors(&tiny_spec(), &tensors).unwrap();
    assert_eq!(
        format::quantize_int8_file(&f32_file, &Default::default()).unwrap_err(),
        WriteError::OutOfRange {
            tensor: TensorId::InputEncoderBias,
            index: 0
        }
    );
}
