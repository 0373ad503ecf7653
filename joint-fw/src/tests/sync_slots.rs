//! Several boards on one simulated wire: sync replies chained in slot order, missing boards,
//! cancelled replies.

use super::*;

#[test]
fn sync_replies_chain_in_address_order_without_collisions() {
    let mut bus = Bus::new(6);
    let req = wire(Address::Broadcast, sync(&[100, -100, 0, 1000, -1000, 5]));
    // 1 Mbaud: 10 µs per byte.
    let bytes = bus.exchange(&req, 1000, 10, 3000, None);
    let frames = frames_by_sender(&bytes);
    let order: std::vec::Vec<u8> = frames.iter().map(|f| f.0).collect();
    assert_eq!(order, [1, 2, 3, 4, 5, 6]);
    // Chained: each reply starts one reply delay (a character time, 10 µs) after the previous
    // one ended (its last byte, sent at w[0].2, is heard 10 µs later).
    for w in frames.windows(2) {
        assert_eq!(w[1].1, w[0].2 + 10 + 10, "gap between slots");
    }
    let total: usize = req.len() + bytes.len();
    assert!(total <= 84, "sync cycle is {total} bytes");
    for (i, b) in bus.boards.iter().enumerate() {
        assert_eq!(b.hardware().duty(), [100, -100, 0, 1000, -1000, 5][i]);
    }
}

#[test]
fn a_missing_board_costs_one_slot_not_a_collision() {
    let mut bus = Bus::new(6);
    let slot = bus.boards[0].slot_us();
    assert_eq!(slot, 120 + 10 + 20); // 12 bytes at 1 Mbaud + reply delay + 20 µs
    let req = wire(Address::Broadcast, sync(&[1, 2, 3, 4, 5, 6]));
    let bytes = bus.exchange(&req, 1000, 10, 5000, Some(3));
    let frames = frames_by_sender(&bytes);
    let order: std::vec::Vec<u8> = frames.iter().map(|f| f.0).collect();
    assert_eq!(order, [1, 2, 4, 5, 6]);
    // Board 4 waited for its time slot: its reply delay and 3 slots after the request.
    let b4 = frames.iter().find(|f| f.0 == 4).unwrap();
    assert_eq!(b4.1, 1000 + 10 + 3 * slot);
    // Nobody ever talks before the slot of the board before it has ended.
    assert!(frames.windows(2).all(|w| w[1].1 > w[0].2));
}

#[test]
fn board_in_slot_i_waits_for_its_deadline_when_it_hears_nothing() {
    let mut b = board(5);
    let cfg = Config {
        sync_slot_us: 500,
        ..Config::default()
    };
    reply(&mut b, Address::Board(5), Request::Configure(cfg), 0);
    send(&mut b, &wire(Address::Broadcast, sync(&[0; 6])), 10_000);
    // The request ended at 10 ms; one character time (10 µs) of reply delay, then 4 slots.
    assert_eq!(
        b.tx_release(),
        Release::AfterBoard {
            prev: 4,
            deadline_us: 12_010
        }
    );
    assert_eq!(b.poll_tx(12_009), None);
    assert!(b.poll_tx(12_010).is_some());
}

#[test]
fn a_new_request_cancels_a_pending_slot_reply() {
    let mut b = board(6);
    send(&mut b, &wire(Address::Broadcast, sync(&[0; 6])), 0);
    assert!(b.tx_ready_at().is_some());
    send(&mut b, &wire(Address::Board(2), Request::GetState), 50);
    assert_eq!(b.tx_ready_at(), None);
    assert!(drain(&mut b, 10_000).is_empty());
}

#[test]
fn sync_not_naming_the_board_gets_no_reply() {
    let mut b = board(6);
    send(&mut b, &wire(Address::Broadcast, sync(&[0; 5])), 0);
    assert!(drain(&mut b, 1_000_000).is_empty());
    assert_eq!(b.hardware().duty(), 0);
}
