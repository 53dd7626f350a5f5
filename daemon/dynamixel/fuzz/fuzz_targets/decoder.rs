//! Any byte stream, cut anywhere: the decoder never panics, every frame it yields re-encodes to
//! a packet that decodes to the same frame, and instruction decoding never panics either.
#![no_main]

use dynamixel::instruction::Instruction;
use dynamixel::packet::encode_instruction;
use dynamixel::Decoder;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (cuts, bytes) = data.split_at(data.len().min(4));
    let mut d = Decoder::new(512);
    let mut at = 0;
    let mut k = 0;
    while at < bytes.len() {
        let step = 1 + cuts.get(k % cuts.len().max(1)).copied().unwrap_or(7) as usize;
        k += 1;
        let end = (at + step).min(bytes.len());
        d.push(&bytes[at..end]);
        at = end;
        while let Some(f) = d.next_frame() {
            let Ok(f) = f else { continue };
            let _ = Instruction::decode(f.instruction, f.params);
            if f.id == 0xFE && f.instruction == 0x55 {
                continue; // Fast replies are not stuffed: re-encoding them stuffed differs.
            }
            let (id, inst, params) = (f.id, f.instruction, f.params.to_vec());
            let mut wire = Vec::new();
            encode_instruction(id, inst, &params, &mut wire);
            let mut d2 = Decoder::new(512);
            d2.push(&wire);
            let g = d2.next_frame().expect("complete").expect("valid");
            assert_eq!((g.id, g.instruction, g.params), (id, inst, &params[..]));
        }
        if at % 64 == 0 {
            d.on_gap();
        }
    }
});
