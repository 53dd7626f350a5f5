//! Fast Sync Read (0x8A): the request layout of Sync Read; the devices answer together in one
//! combined status packet from ID 0xFE (see [`crate::status::FastReply`]), which is not stuffed.

pub use super::sync_read::SyncRead as FastSyncRead;
