//! The sync cycle: one broadcast frame with every joint's duty, one reply per board in slot
//! order. A missing board costs its slot (the boards after it answer at their slot deadline),
//! so a silent board is reported after one cycle deadline while the others keep running.

use std::time::Duration;

use protocol::v2::{Address, Frame, Request, Response, Sync, SyncState, MAX_BOARDS};

use super::client::{Rx, V2Client};
use crate::timing::wire_time;
use crate::transport::Transport;
use crate::{BusError, BusResult};

/// What one sync cycle brought back.
#[derive(Debug, Clone, PartialEq)]
pub struct SyncReport {
    /// `replies[i]`: the state of the board at address `i + 1`, `None` if it did not answer
    /// (silent, or its reply was corrupted).
    pub replies: Vec<Option<SyncState>>,
    /// Frames dropped during the cycle (CRC, COBS, ...).
    pub dropped: u32,
    /// Collisions seen during the cycle.
    pub collisions: u32,
    /// From handing the request to the transport to the last reply (or the deadline).
    pub duration: Duration,
    /// Bytes on the wire this cycle (request and the replies received).
    pub bytes: usize,
    /// Bytes of the request frame.
    pub request_bytes: usize,
}

impl SyncReport {
    /// Addresses that did not answer.
    pub fn missing(&self) -> Vec<u8> {
        self.replies
            .iter()
            .enumerate()
            .filter(|(_, r)| r.is_none())
            .map(|(i, _)| i as u8 + 1)
            .collect()
    }
    /// Whether every board answered.
    pub fn complete(&self) -> bool {
        self.replies.iter().all(Option::is_some)
    }
}

impl<T: Transport> V2Client<T> {
    /// One sync cycle: `duties[i]` for the board at address `i + 1`. Never retried (the next
    /// cycle is the retry); an error only for a transport failure or a bad argument.
    pub fn sync(&mut self, duties: &[i16]) -> BusResult<SyncReport> {
        let n = duties.len();
        let duties_vec = heapless::Vec::from_slice(duties).map_err(|_| BusError::BadArgument {
            port: self.port(),
            link: 0,
            reason: format!("a sync carries at most {MAX_BOARDS} duties, got {n}"),
        })?;
        let before = self.stats.clone();
        let t0 = self.t.now();
        let out = self.send(
            Address::Broadcast,
            Request::Sync(Sync { duties: duties_vec }),
        )?;
        // Worst case: the first reply waits its delay, every slot runs to its deadline, the
        // last board answers in full.
        let extra = self.reply_delay + self.slot * n.saturating_sub(1) as u32;
        // from the moment the sync was handed to the port (see `V2Client::transact`)
        let deadline =
            self.t.now() + self.timing.deadline(out, 12, extra) + wire_time(12, self.timing.baud);
        let mut replies = vec![None; n];
        let mut got = 0;
        let mut bytes = out;
        while got < n {
            match self.receive(deadline)? {
                Rx::Timeout => break,
                Rx::Bad(..) => {}
                Rx::Frame(Frame::Response {
                    from,
                    msg: Response::Sync(s),
                }) if (1..=n).contains(&(from as usize)) => {
                    let slot = &mut replies[from as usize - 1];
                    if slot.is_some() {
                        // Two boards answering for one address.
                        self.stats.collisions += 1;
                    } else {
                        *slot = Some(s);
                        got += 1;
                        bytes += protocol::v2::encode_frame(&Frame::Response {
                            from,
                            msg: Response::Sync(s),
                        })
                        .map(|w| w.len())
                        .unwrap_or(0);
                        self.stats.replies += 1;
                        // Slots go in address order: after the last board's reply nothing
                        // more is coming, whoever is missing.
                        if from as usize == n {
                            break;
                        }
                    }
                }
                Rx::Frame(_) => self.stats.unexpected += 1,
            }
        }
        self.stats.timeouts += (n - got) as u64;
        let duration = self.t.now() - t0;
        self.stats.cycle(duration);
        let dropped =
            (self.stats.crc_errors + self.stats.framing_errors + self.stats.message_errors)
                - (before.crc_errors + before.framing_errors + before.message_errors);
        Ok(SyncReport {
            replies,
            dropped: dropped as u32,
            collisions: (self.stats.collisions - before.collisions) as u32,
            duration,
            bytes,
            request_bytes: out,
        })
    }
}
