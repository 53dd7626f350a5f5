//! Single-device instructions: Ping, Read, Write, Reg Write, Action, Factory Reset, Reboot,
//! Clear, Control Table Backup.

use tokio::io::{AsyncRead, AsyncWrite};
use tokio::time::Instant;

use super::{Master, Response};
use crate::error::{Error, Result};
use crate::instruction::{code, Backup, Clear, FactoryReset, Instruction, PingReply, Read, Write};
use crate::packet::{BROADCAST_ID, MAX_DEVICE_ID};

fn check_unicast(id: u8) -> Result<()> {
    if id > MAX_DEVICE_ID {
        return Err(Error::InvalidRequest(format!("ID {id} is not a device ID (0..=252)")));
    }
    Ok(())
}

impl<T: AsyncRead + AsyncWrite + Unpin> Master<T> {
    fn encode(&mut self, id: u8, instruction: Instruction<'_>) {
        self.tx.clear();
        instruction.encode(id, &mut self.tx);
    }

    /// Ping one device: its Model Number and firmware version.
    pub async fn ping(&mut self, id: u8) -> Result<Response<PingReply>> {
        check_unicast(id)?;
        self.encode(id, Instruction::Ping);
        let alert = self.transact_one(id, 3).await?;
        let data = PingReply::decode(self.reply.params()).map_err(|_| Error::ReplyLength {
            id,
            expected: 3,
            received: self.reply.params().len(),
        })?;
        Ok(Response { id, alert, data })
    }

    /// Broadcast Ping: every device that answers within `window`, in order of arrival.
    pub async fn broadcast_ping(
        &mut self,
        window: std::time::Duration,
    ) -> Result<Vec<Response<PingReply>>> {
        self.encode(BROADCAST_ID, Instruction::Ping);
        self.send().await?;
        let deadline = Instant::now() + window;
        let mut found = Vec::new();
        loop {
            let started = Instant::now();
            match self.recv_status(None, deadline, started).await {
                Ok(()) => {
                    let alert = self.reply.error().alert();
                    if let Ok(data) = PingReply::decode(self.reply.params()) {
                        found.push(Response { id: self.reply.id, alert, data });
                    }
                }
                Err(Error::Timeout { .. }) => return Ok(found),
                Err(e) => return Err(e),
            }
        }
    }

    /// Read `buf.len()` bytes from `address`.
    pub async fn read(&mut self, id: u8, address: u16, buf: &mut [u8]) -> Result<Response<()>> {
        check_unicast(id)?;
        let length = u16::try_from(buf.len())
            .map_err(|_| Error::InvalidRequest("read length over 65535".into()))?;
        self.encode(id, Instruction::Read(Read { address, length }));
        let alert = self.transact_one(id, buf.len()).await?;
        buf.copy_from_slice(self.reply.params());
        Ok(Response { id, alert, data: () })
    }

    pub async fn read_u8(&mut self, id: u8, address: u16) -> Result<Response<u8>> {
        let mut b = [0u8; 1];
        let r = self.read(id, address, &mut b).await?;
        Ok(Response { id, alert: r.alert, data: b[0] })
    }
    pub async fn read_u16(&mut self, id: u8, address: u16) -> Result<Response<u16>> {
        let mut b = [0u8; 2];
        let r = self.read(id, address, &mut b).await?;
        Ok(Response { id, alert: r.alert, data: u16::from_le_bytes(b) })
    }
    pub async fn read_i16(&mut self, id: u8, address: u16) -> Result<Response<i16>> {
        let r = self.read_u16(id, address).await?;
        Ok(Response { id, alert: r.alert, data: r.data as i16 })
    }
    pub async fn read_u32(&mut self, id: u8, address: u16) -> Result<Response<u32>> {
        let mut b = [0u8; 4];
        let r = self.read(id, address, &mut b).await?;
        Ok(Response { id, alert: r.alert, data: u32::from_le_bytes(b) })
    }
    pub async fn read_i32(&mut self, id: u8, address: u16) -> Result<Response<i32>> {
        let r = self.read_u32(id, address).await?;
        Ok(Response { id, alert: r.alert, data: r.data as i32 })
    }

    /// Write `data` at `address`. With the broadcast ID no reply is awaited.
    pub async fn write(&mut self, id: u8, address: u16, data: &[u8]) -> Result<Response<()>> {
        self.write_inner(code::WRITE, id, address, data).await
    }
    pub async fn write_u8(&mut self, id: u8, address: u16, v: u8) -> Result<Response<()>> {
        self.write(id, address, &[v]).await
    }
    pub async fn write_u16(&mut self, id: u8, address: u16, v: u16) -> Result<Response<()>> {
        self.write(id, address, &v.to_le_bytes()).await
    }
    pub async fn write_i16(&mut self, id: u8, address: u16, v: i16) -> Result<Response<()>> {
        self.write(id, address, &v.to_le_bytes()).await
    }
    pub async fn write_u32(&mut self, id: u8, address: u16, v: u32) -> Result<Response<()>> {
        self.write(id, address, &v.to_le_bytes()).await
    }
    pub async fn write_i32(&mut self, id: u8, address: u16, v: i32) -> Result<Response<()>> {
        self.write(id, address, &v.to_le_bytes()).await
    }

    /// Reg Write: the device holds the write until [`Master::action`].
    pub async fn reg_write(&mut self, id: u8, address: u16, data: &[u8]) -> Result<Response<()>> {
        self.write_inner(code::REG_WRITE, id, address, data).await
    }

    async fn write_inner(
        &mut self,
        inst: u8,
        id: u8,
        address: u16,
        data: &[u8],
    ) -> Result<Response<()>> {
        if id != BROADCAST_ID {
            check_unicast(id)?;
        }
        if data.is_empty() {
            return Err(Error::InvalidRequest("write of no data".into()));
        }
        let w = Write { address, data };
        let instruction =
            if inst == code::WRITE { Instruction::Write(w) } else { Instruction::RegWrite(w) };
        self.encode(id, instruction);
        self.transact_ack(id).await
    }

    pub async fn action(&mut self, id: u8) -> Result<Response<()>> {
        self.encode(id, Instruction::Action);
        self.transact_ack(id).await
    }

    pub async fn factory_reset(&mut self, id: u8, mode: FactoryReset) -> Result<Response<()>> {
        self.encode(id, Instruction::FactoryReset(mode));
        self.transact_ack(id).await
    }

    /// Reboot: clears a latched hardware error; RAM returns to its defaults.
    pub async fn reboot(&mut self, id: u8) -> Result<Response<()>> {
        self.encode(id, Instruction::Reboot);
        self.transact_ack(id).await
    }

    pub async fn clear(&mut self, id: u8, what: Clear) -> Result<Response<()>> {
        self.encode(id, Instruction::Clear(what));
        self.transact_ack(id).await
    }

    pub async fn control_table_backup(&mut self, id: u8, op: Backup) -> Result<Response<()>> {
        self.encode(id, Instruction::ControlTableBackup(op));
        self.transact_ack(id).await
    }
}
