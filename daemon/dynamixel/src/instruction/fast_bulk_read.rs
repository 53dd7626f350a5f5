//! Fast Bulk Read (0x9A): the request layout of Bulk Read; one combined, unstuffed reply from ID
//! 0xFE (see [`crate::status::FastReply`]).

pub use super::bulk_read::BulkRead as FastBulkRead;
