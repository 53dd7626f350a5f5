//! DYNAMIXEL Protocol 2.0.
//!
//! - [`packet`], [`bytestuff`], [`crc`]: framing, byte stuffing and CRC of the wire format;
//! - [`decoder`]: a streaming decoder that resynchronises after garbage and never panics;
//! - [`instruction`]: one module per instruction, with encode and decode (device side);
//! - [`status`]: status packets and the combined replies of the Fast reads;
//! - [`master`]: an async master over any `AsyncRead + AsyncWrite`;
//! - [`control_table`], [`units`]: the X430 control tables per model and the SI conversions.
//!
//! The crate knows nothing of controllers or plants.

pub mod bytestuff;
pub mod control_table;
pub mod crc;
pub mod decoder;
pub mod error;
pub mod instruction;
pub mod master;
pub mod packet;
pub mod sequence;
pub mod status;
pub mod units;

pub use control_table::{Model, ModelSpec};
pub use decoder::Decoder;
pub use error::{DecodeError, Error, ErrorByte, ErrorKind, ErrorNumber};
pub use instruction::Instruction;
pub use master::{Master, Response, Timing};
pub use packet::{Frame, BROADCAST_ID};
