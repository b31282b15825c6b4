//! The runtime's `ufmt` feature: firmware that links no `core::fmt` (the example in
//! `firmware/`) prints a refused file or call through `ufmt::uDebug`, and it says what
//! `Debug` says, context included.

use runtime::format::{Shape, TensorId};
use runtime::{ActError, LoadError, Policy};

fn udebug<T: ufmt::uDebug>(v: &T) -> String {
    let mut s = String::new();
    ufmt::uwrite!(s, "{:?}", v).expect("a String takes everything");
    s
}

#[test]
fn errors_print_the_same_through_ufmt_and_debug() {
    let truncated = Policy::from_bytes(&[0u8; 3]).expect_err("3 bytes are no weights file");
    let loads = [
        truncated,
        LoadError::BadMagic { found: *b"NOPE" },
        LoadError::ShapeMismatch {
            tensor: TensorId::GruWeightHh,
            expected: Shape {
                rows: 192,
                cols: 64,
            },
            actual: Shape { rows: 64, cols: 64 },
        },
        LoadError::UnexpectedTensor {
            index: 3,
            expected: Some(TensorId::Fc1Bias),
            found: None,
        },
    ];
    for e in loads {
        assert_eq!(udebug(&e), format!("{e:?}"));
    }
    let act = ActError::ObservationLength {
        expected: 75,
        actual: 74,
    };
    assert_eq!(udebug(&act), format!("{act:?}"));
    assert_eq!(
        udebug(&act),
        "ObservationLength { expected: 75, actual: 74 }"
    );
}
