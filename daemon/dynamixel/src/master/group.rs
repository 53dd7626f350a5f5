//! Group instructions to the broadcast ID: Sync Read/Write, Fast Sync Read, Bulk Read/Write,
//! Fast Bulk Read. No allocation: callers pass their buffers.

use tokio::io::{AsyncRead, AsyncWrite};
use tokio::time::Instant;

use super::Master;
use crate::error::{Error, Result};
use crate::instruction::{BulkReadEntry, BulkWriteEntry, Instruction, SyncRead};
use crate::packet::{PacketWriter, BROADCAST_ID, MAX_DEVICE_ID};
use crate::status::FastReply;

/// Which devices of a group read reported the Alert flag, by position in the request.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Alerts([u64; 4]);

impl Alerts {
    fn set(&mut self, index: usize) {
        self.0[index / 64] |= 1 << (index % 64);
    }
    pub fn get(&self, index: usize) -> bool {
        index < 256 && self.0[index / 64] & (1 << (index % 64)) != 0
    }
    pub fn any(&self) -> bool {
        self.0.iter().any(|w| *w != 0)
    }
}

fn check_ids(ids: &[u8]) -> Result<()> {
    if ids.is_empty() || ids.len() > 253 {
        return Err(Error::InvalidRequest(format!("{} IDs in a group instruction", ids.len())));
    }
    if let Some(bad) = ids.iter().find(|&&id| id > MAX_DEVICE_ID) {
        return Err(Error::InvalidRequest(format!("ID {bad} is not a device ID")));
    }
    for (i, id) in ids.iter().enumerate() {
        if ids[..i].contains(id) {
            return Err(Error::InvalidRequest(format!("ID {id} listed twice")));
        }
    }
    Ok(())
}

impl<T: AsyncRead + AsyncWrite + Unpin> Master<T> {
    /// Sync Read of `length` bytes at `address` from each of `ids`; `data` receives them
    /// concatenated in the order of `ids` (`ids.len() * length` bytes).
    pub async fn sync_read(
        &mut self,
        address: u16,
        length: u16,
        ids: &[u8],
        data: &mut [u8],
    ) -> Result<Alerts> {
        self.group_read_prepare(ids, length, data.len())?;
        self.tx.clear();
        Instruction::SyncRead(SyncRead { address, length, ids }).encode(BROADCAST_ID, &mut self.tx);
        let sent = self.send().await?;
        self.collect_separate(ids.iter().map(|&id| (id, length as usize)), sent, data).await
    }

    /// Fast Sync Read: one combined reply. A missing device spoils it: fall back to
    /// [`Master::sync_read`].
    pub async fn fast_sync_read(
        &mut self,
        address: u16,
        length: u16,
        ids: &[u8],
        data: &mut [u8],
    ) -> Result<Alerts> {
        self.group_read_prepare(ids, length, data.len())?;
        self.tx.clear();
        Instruction::FastSyncRead(SyncRead { address, length, ids })
            .encode(BROADCAST_ID, &mut self.tx);
        let sent = self.send().await?;
        self.collect_fast(ids.iter().map(|&id| (id, length as usize)), sent, data).await
    }

    /// Sync Write of `length` bytes at `address`: `data` holds each device's bytes in the order
    /// of `ids`. No reply.
    pub async fn sync_write(
        &mut self,
        address: u16,
        length: u16,
        ids: &[u8],
        data: &[u8],
    ) -> Result<()> {
        check_ids(ids)?;
        if length == 0 || data.len() != ids.len() * length as usize {
            return Err(Error::InvalidRequest(format!(
                "sync write of {} data bytes for {} IDs of {length} bytes",
                data.len(),
                ids.len()
            )));
        }
        self.tx.clear();
        let mut w = PacketWriter::instruction(
            BROADCAST_ID,
            crate::instruction::code::SYNC_WRITE,
            &mut self.tx,
        );
        w.u16(address).u16(length);
        for (id, chunk) in ids.iter().zip(data.chunks_exact(length as usize)) {
            w.byte(*id).bytes(chunk);
        }
        w.finish();
        self.send().await?;
        Ok(())
    }

    /// Bulk Read: `data` receives each entry's bytes concatenated in entry order.
    pub async fn bulk_read(
        &mut self,
        entries: &[BulkReadEntry],
        data: &mut [u8],
    ) -> Result<Alerts> {
        self.bulk_read_prepare(entries, data.len(), false)?;
        let sent = self.send().await?;
        self.collect_separate(entries.iter().map(|e| (e.id, e.length as usize)), sent, data).await
    }

    /// Fast Bulk Read: one combined reply.
    pub async fn fast_bulk_read(
        &mut self,
        entries: &[BulkReadEntry],
        data: &mut [u8],
    ) -> Result<Alerts> {
        self.bulk_read_prepare(entries, data.len(), true)?;
        let sent = self.send().await?;
        self.collect_fast(entries.iter().map(|e| (e.id, e.length as usize)), sent, data).await
    }

    /// Bulk Write: each entry's data at its own address. No reply.
    pub async fn bulk_write(&mut self, entries: &[BulkWriteEntry<'_>]) -> Result<()> {
        if entries.is_empty() {
            return Err(Error::InvalidRequest("bulk write without entries".into()));
        }
        for (i, e) in entries.iter().enumerate() {
            if e.id > MAX_DEVICE_ID || e.data.is_empty() || e.data.len() > u16::MAX as usize {
                return Err(Error::InvalidRequest(format!(
                    "bulk write entry {i} (ID {}) is invalid",
                    e.id
                )));
            }
            if entries[..i].iter().any(|x| x.id == e.id) {
                return Err(Error::InvalidRequest(format!("ID {} listed twice", e.id)));
            }
        }
        self.tx.clear();
        let mut w = PacketWriter::instruction(
            BROADCAST_ID,
            crate::instruction::code::BULK_WRITE,
            &mut self.tx,
        );
        for e in entries {
            w.byte(e.id).u16(e.address).u16(e.data.len() as u16).bytes(e.data);
        }
        w.finish();
        self.send().await?;
        Ok(())
    }

    fn group_read_prepare(&self, ids: &[u8], length: u16, data_len: usize) -> Result<()> {
        check_ids(ids)?;
        if length == 0 || data_len != ids.len() * length as usize {
            return Err(Error::InvalidRequest(format!(
                "buffer of {data_len} bytes for {} IDs of {length} bytes",
                ids.len()
            )));
        }
        Ok(())
    }

    fn bulk_read_prepare(
        &mut self,
        entries: &[BulkReadEntry],
        data_len: usize,
        fast: bool,
    ) -> Result<()> {
        let mut ids = [0u8; 253];
        if entries.is_empty() || entries.len() > ids.len() {
            return Err(Error::InvalidRequest(format!("{} bulk read entries", entries.len())));
        }
        for (i, e) in entries.iter().enumerate() {
            ids[i] = e.id;
            if e.length == 0 {
                return Err(Error::InvalidRequest(format!("bulk read entry {i} has length 0")));
            }
        }
        check_ids(&ids[..entries.len()])?;
        let total: usize = entries.iter().map(|e| e.length as usize).sum();
        if total != data_len {
            return Err(Error::InvalidRequest(format!(
                "buffer of {data_len} bytes for {total} bytes of bulk read"
            )));
        }
        self.tx.clear();
        let inst = if fast {
            crate::instruction::code::FAST_BULK_READ
        } else {
            crate::instruction::code::BULK_READ
        };
        let mut w = PacketWriter::instruction(BROADCAST_ID, inst, &mut self.tx);
        for e in entries {
            w.bytes(&e.to_bytes());
        }
        w.finish();
        Ok(())
    }

    /// One status packet per device, in request order.
    async fn collect_separate(
        &mut self,
        parts: impl Iterator<Item = (u8, usize)> + Clone,
        sent: usize,
        data: &mut [u8],
    ) -> Result<Alerts> {
        let n = parts.clone().count();
        let max = parts.clone().map(|(_, l)| l).max().unwrap_or(0);
        let started = Instant::now();
        let deadline = started + self.timing.reply_deadline(sent, n, max);
        let mut alerts = Alerts::default();
        let mut at = 0;
        for (i, (id, len)) in parts.enumerate() {
            self.recv_status(Some(id), deadline, started).await?;
            if self.check_reply()? {
                alerts.set(i);
            }
            self.check_reply_len(len)?;
            data[at..at + len].copy_from_slice(self.reply.params());
            at += len;
        }
        Ok(alerts)
    }

    /// One combined status packet from ID 0xFE.
    async fn collect_fast(
        &mut self,
        parts: impl Iterator<Item = (u8, usize)> + Clone,
        sent: usize,
        data: &mut [u8],
    ) -> Result<Alerts> {
        let n = parts.clone().count();
        let total: usize = parts.clone().map(|(_, l)| 4 + l).sum();
        let started = Instant::now();
        let deadline = started + self.timing.reply_deadline(sent, n, total);
        self.recv_status(Some(BROADCAST_ID), deadline, started).await?;
        let mut lengths = [0usize; 253];
        let mut expected_ids = [0u8; 253];
        for (i, (id, l)) in parts.enumerate() {
            lengths[i] = l;
            expected_ids[i] = id;
        }
        let lengths = &lengths[..n];
        let mut alerts = Alerts::default();
        let mut fault: Option<Error> = None;
        let mut offsets = [0usize; 253];
        let mut acc = 0;
        for (i, l) in lengths.iter().enumerate() {
            offsets[i] = acc;
            acc += l;
        }
        let raw = &self.reply.raw;
        let received = raw.len();
        let ok = FastReply::parts(raw, lengths, &mut |i, p| {
            if fault.is_some() {
                return;
            }
            if p.id != expected_ids[i] {
                fault = Some(Error::UnexpectedId { expected: expected_ids[i], received: p.id });
                return;
            }
            if let Some(number) = p.error.number() {
                fault = Some(Error::Device { id: p.id, number, alert: p.error.alert() });
                return;
            }
            if p.error.alert() {
                alerts.set(i);
            }
            data[offsets[i]..offsets[i] + p.data.len()].copy_from_slice(p.data);
        });
        if ok.is_none() {
            self.stats.unexpected += 1;
            let expected: usize = lengths.iter().map(|l| 2 + l).sum::<usize>() + 2 * (n - 1);
            return Err(Error::ReplyLength { id: BROADCAST_ID, expected, received });
        }
        if let Some(e) = fault {
            match e {
                Error::Device { .. } => self.stats.device_errors += 1,
                _ => self.stats.unexpected += 1,
            }
            return Err(e);
        }
        Ok(alerts)
    }
}
