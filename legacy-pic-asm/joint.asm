;==============================================================================
; joint.asm - firmware of the original PIC18F1220 joint board (legacy bus)
;
; One board per arm joint. Six boards share one 115200 baud 8N1 serial line
; with the PC. The wire protocol (docs/reference.md section 2, PROTOCOL.md
; "Legacy") has no framing, no checksum and no timeout; every transaction
; starts with a command byte
;
;       cmd = (link << 4) | op
;
;   op 0  read encoder bits 15..8, latching all 16 bits   -> 1 reply byte
;   op 1  read encoder bits 7..0 from the latch            -> 1 reply byte
;   op 2  write PWM: hi = mag >> 2, lo = (mag & 3) | dir   (dir 0x04 = positive)
;   op 3  preset encoder: value >> 8, value & 0xFF
;   op 4  read ADC (AN0, ADRESH, left-justified)           -> 1 reply byte
;   op 5..15: ignored (no data bytes follow)
;
; Data bytes are not marked: a PWM hi byte of 0x64 looks like "link 6, op 4".
; So EVERY board follows the framing of EVERY command on the bus, whatever
; its link, and skips the two data bytes of ops 2 and 3. A board only acts on
; (and only answers) commands carrying its own link number.
;
; Build (one image per link; the link is fixed at assembly time):
;       gpasm -p p18f1220 -D LINK=3 -o build/joint-link3.hex joint.asm
; Optional: -D RESYNC=0 builds the strict reference behaviour (no gap resync).
;           -D CMD_WATCHDOG_MS=<1..262> sets the command watchdog period
;           (default 100); -D CMD_WATCHDOG_MS=0 assembles the watchdog out.
; See README.md and the Makefile.
;
; Wire-compatible improvements over the reference firmware:
;   * Op 0 latches all 16 bits; op 1 answers from the latch, so a position
;     read cannot tear between the two halves (the reference's intent).
;   * Gap resynchronisation: if the line stays idle for about 1 ms (roughly
;     12 byte times at 115200 baud) in the middle of a 3-byte transaction,
;     the parser drops the partial transaction and waits for a command byte.
;     A lost or corrupted byte then costs one transaction instead of leaving
;     the board out of step with the bus for ever. A PC that sends each
;     3-byte transaction in one write never leaves such a gap.
;   * TX idles high from the first instruction: no stray byte at power-up.
;   * Receive overrun (OERR) is cleared, so one missed deadline cannot stop
;     the receiver for good; framing errors (FERR) drop the byte.
;   * The ADC converts continuously in the background; op 4 answers at once
;     with the latest conversion instead of waiting for one.
;   * ADCON2 = 0x0A (hardware acquisition time 2 Tad) instead of the listing's
;     0x02; see the ADC set-up below for why.
;
; Safety addition (no byte on the wire changes):
;   * Command watchdog: if no complete command for THIS link (ops 0..4) has
;     arrived for CMD_WATCHDOG_MS (100 ms by default), the PWM duty goes to 0
;     and the direction pin low, as a "PWM 0" command would leave them. A
;     crashed or unplugged PC then stops the joint instead of leaving the last
;     duty applied. Timed by Timer1, which nothing else uses; see wdt_rearm.
;
; Pins (PIC18F1220, 18-pin):
;   RA0/AN0   analog input (motor current / potentiometer), read by op 4
;   RA3       encoder channel B (direction)
;   RB0/INT0  encoder channel A (count on its falling edge)
;   RB1/TX    UART transmit to the PC
;   RB4/RX    UART receive from the PC
;   RB3/CCP1  PWM to the H-bridge (10 kHz, 10-bit duty, 800 counts = 100 %)
;   RB2       H-bridge direction: high for a positive command.
;             (*reading*: the reference names "a separate direction pin" but
;             not which; RB2 is the free output next to CCP1.)
;
; Encoder direction convention: at a falling edge of A, B high counts up
; (+1) and B low counts down (-1). The count is 16 bits, wraps modulo 65536
; and starts at 0x8000; the PC unwraps it.
;
; Interrupts (RCON.IPEN = 1, two priority levels):
;   high (0x0008): INT0 encoder edge only, so no edge waits behind anything.
;                  Uses the fast-return shadow registers.
;   low  (0x0018): UART receive (bytes go into a 16-byte ring buffer),
;                  ADC conversion done (result kept in adc_value) and
;                  Timer1 overflow (the command watchdog tripped).
; The main loop does all the protocol work: it drains the ring buffer
; through the framing parser and dispatches on cmd & 0x0F.
;==============================================================================

        list    p=18f1220
        radix   dec                     ; gpasm defaults to hex: 10 would be 16!
        #include <p18f1220.inc>
        errorlevel -302                 ; "not in bank 0": SFRs are in the access bank
        errorlevel -1301                ; "default destination access bank": intended

;------------------------------------------------------------------------------
; Assembly-time options
;------------------------------------------------------------------------------
        ifndef LINK
        error   "LINK is not defined: assemble with gpasm -D LINK=<1..15>"
        endif
        if (LINK < 1) || (LINK > 15)
        error   "LINK must be 1..15 (the link number is the high nibble of cmd)"
        endif

        ifndef RESYNC
#define RESYNC 1                        ; 1: resync after an idle gap mid-transaction
        endif

        ; Command watchdog period in ms; 0 assembles it out. 100 ms by default,
        ; the period of the new boards' watchdog and of the host's own
        ; silence check (safety.watchdog_ms): the host's loop (200 Hz) writes
        ; every joint's PWM each cycle, so 100 ms is some 20 missed cycles,
        ; and a joint at full duty runs on for no longer than on a new board.
        ifndef CMD_WATCHDOG_MS
#define CMD_WATCHDOG_MS 100
        endif
        if (CMD_WATCHDOG_MS < 0) || (CMD_WATCHDOG_MS > 262)
        error   "CMD_WATCHDOG_MS must be 0 (off) or 1..262 (Timer1 at 4 us per tick overflows after 262 ms)"
        endif

MY_LINK_NIBBLE  equ     (LINK << 4)     ; cmd & 0xF0 of commands for this board

; Protocol constants (mirror protocol/src/legacy.rs)
OP_READ_ENC_HI  equ     0
OP_READ_ENC_LO  equ     1
OP_WRITE_PWM    equ     2
OP_WRITE_ENC    equ     3
OP_READ_ADC     equ     4
PWM_DIR_BIT     equ     2               ; bit of the second PWM byte: 1 = positive
ENCODER_RESET_H equ     0x80            ; count after reset = 0x8000
ENCODER_RESET_L equ     0x00

DIR_PIN         equ     2               ; RB2 = H-bridge direction (LATB bit)
ENC_B_PIN       equ     3               ; RA3 = encoder channel B (PORTA bit)

; Main-loop passes between the end of one ADC conversion and the start of
; the next (the datasheet asks for 2 Tad = 8 us after a conversion before the
; next acquisition; each pass takes at least 1.5 us).
ADC_REST_PASSES equ     8

; Command watchdog: Timer1 counts Fosc/4 / 8 = 250 ticks per ms and is loaded
; with 65536 - period so that it overflows (TMR1IF) when the period is up.
T1CON_WDT       equ     0x30            ; RD16 = 0, prescale 1:8, internal, off
WDT_TICKS       equ     CMD_WATCHDOG_MS * 250
WDT_RELOAD      equ     65536 - WDT_TICKS

;------------------------------------------------------------------------------
; Configuration bits
;------------------------------------------------------------------------------
        config  OSC = INTIO2            ; internal oscillator, RA6/RA7 are I/O
        config  FSCM = OFF, IESO = OFF
        config  PWRT = ON, BOR = OFF
        config  WDT = OFF
        config  MCLRE = OFF             ; RA5 is an input; no reset pin needed
        config  STVR = ON, LVP = OFF, DEBUG = OFF

;------------------------------------------------------------------------------
; RAM (access bank 0x00..0x7F, so no BSR juggling anywhere)
;------------------------------------------------------------------------------
        cblock  0x00
        ; encoder (written by the high-priority ISR)
        enc_h                           ; count bits 15..8
        enc_l                           ; count bits 7..0
        latch_l                         ; low byte latched by op 0, sent by op 1
        ; receive ring buffer indices (head: ISR writes, tail: main reads)
        rx_head
        rx_tail
        ; framing parser (main loop only)
        p_state                         ; 0 = expect command, 1 = data 1, 2 = data 2
        p_op                            ; op of the transaction being followed
        p_mine                          ; nonzero if that transaction is for us
        p_data1                         ; first data byte
        rx_byte                         ; byte being parsed
        tmp
        ; ADC
        adc_value                       ; latest ADRESH
        adc_rest                        ; passes left before the next conversion
        ; low-priority ISR context save
        isr_w
        isr_status
        isr_bsr
        endc

RX_BUF          equ     0x40            ; 16-byte ring buffer 0x40..0x4F
RX_MASK         equ     0x0F

P_COMMAND       equ     0
P_DATA1         equ     1
P_DATA2         equ     2

;------------------------------------------------------------------------------
; WATCHDOG_REARM - a complete command for this link arrived: restart the
; command watchdog's period (nothing when it is assembled out).
;------------------------------------------------------------------------------
WATCHDOG_REARM  macro
        if CMD_WATCHDOG_MS
        rcall   wdt_rearm
        endif
        endm

;------------------------------------------------------------------------------
; Vectors
;------------------------------------------------------------------------------
        org     0x0000
        goto    start

        org     0x0008                  ; high priority vector
        bra     isr_high
        org     0x0018                  ; low priority vector
        bra     isr_low

;------------------------------------------------------------------------------
; isr_high - one falling edge of encoder A. B (RA3) gives the direction.
; Runs in a handful of cycles; WREG/STATUS/BSR are restored by retfie FAST.
;------------------------------------------------------------------------------
isr_high:
        bcf     INTCON, INT0IF
        btfss   PORTA, ENC_B_PIN
        bra     enc_down
        infsnz  enc_l, F                ; +1 with carry into the high byte
        incf    enc_h, F
        retfie  FAST
enc_down:
        movlw   1                       ; -1 with borrow from the high byte
        subwf   enc_l, F
        movlw   0
        subwfb  enc_h, F
        retfie  FAST

;------------------------------------------------------------------------------
; isr_low - UART byte in -> ring buffer; ADC done -> adc_value.
; Saves its own context (the shadow registers belong to the high ISR).
; Uses FSR0 only (the main loop uses FSR1).
;------------------------------------------------------------------------------
isr_low:
        movwf   isr_w
        movff   STATUS, isr_status
        movff   BSR, isr_bsr

isr_rx_loop:
        btfss   PIR1, RCIF              ; the EUSART FIFO holds up to 2 bytes
        bra     isr_rx_done
        btfsc   RCSTA, FERR             ; framing error: read and drop the byte
        bra     isr_rx_drop
        movf    rx_head, W              ; buffer[head] = RCREG
        addlw   RX_BUF
        movwf   FSR0L
        clrf    FSR0H
        movff   RCREG, INDF0
        incf    rx_head, W              ; head = (head + 1) & mask. A full
        andlw   RX_MASK                 ; buffer (16 unread bytes) cannot occur:
        movwf   rx_head                 ; the main loop drains it in microseconds.
        clrf    TMR0L                   ; restart the inter-byte gap timer
        bcf     INTCON, TMR0IF
        bra     isr_rx_loop
isr_rx_drop:
        movf    RCREG, W
        bra     isr_rx_loop
isr_rx_done:
        btfss   RCSTA, OERR             ; overrun stops the receiver: restart it
        bra     isr_adc
        bcf     RCSTA, CREN
        bsf     RCSTA, CREN

isr_adc:
        btfsc   PIR1, ADIF
        rcall   adc_done

        if CMD_WATCHDOG_MS
        btfsc   PIR1, TMR1IF            ; the watchdog period ran out
        rcall   wdt_trip
        endif

isr_low_exit:
        movff   isr_bsr, BSR
        movf    isr_w, W
        movff   isr_status, STATUS      ; last: movf above changed Z/N
        retfie

;------------------------------------------------------------------------------
; start - reset entry: peripherals as in the reference listing, then main.
;------------------------------------------------------------------------------
start:
        movlw   0x72                    ; IRCF = 111 (8 MHz), SCS = internal
        movwf   OSCCON

        ; --- ports ---
        clrf    LATA
        movlw   0x02                    ; PWM pin and direction low; RB1 (TX)
        movwf   LATB                    ; high = line idle, so TRISB below does
                                        ; not pull TX low before the EUSART owns
                                        ; it (a low there is a start bit: every
                                        ; board would send a stray 0xFE at reset)
        movlw   0xC9                    ; RA0 analog in, RA3 encoder B in,
        movwf   TRISA                   ; RA6/RA7 in, the rest outputs
        movlw   0x11                    ; RB0 (INT0, encoder A) and RB4 (RX) in;
        movwf   TRISB                   ; RB1 (TX, driven by the EUSART) out

        ; --- ADC: AN0 only analog, left-justified, Fosc/32 ---
        movlw   0xFE                    ; AN0 analog; AN4..AN6 (RB0, RB1, RB4)
        movwf   ADCON1                  ; digital, or INT0/TX/RX would not work
        ; ADCON2: ADFM = 0 (left-justified), ADCS = Fosc/32 (Tad = 4 us), as in
        ; the reference (0x02), but with ACQT = 2 Tad (0x0A) instead of 0: the
        ; hold capacitor gets an 8 us acquisition timed by the hardware before
        ; every conversion. With ACQT = 0 gpsim 0.31's ADC never finishes a
        ; conversion (GO stays set), and the real chip then relies on software
        ; delays alone; 2 Tad is correct on both. Same result bits.
        movlw   0x0A
        movwf   ADCON2
        movlw   0x01                    ; channel AN0, ADC on
        movwf   ADCON0

        ; --- PWM: Timer2 prescale 1, PR2 = 0xC7 -> 100 us period (10 kHz),
        ;     duty in 1/4 instruction cycles: 800 counts = 100 % ---
        movlw   0xC7
        movwf   PR2
        clrf    CCPR1L                  ; duty 0 until the PC says otherwise
        movlw   0x0C                    ; CCP1 PWM mode, single output P1A = RB3
        movwf   CCP1CON
        movlw   0x04                    ; TMR2ON, prescale 1, postscale 1
        movwf   T2CON

        ; --- EUSART: 115200 baud (117647, 2.1 % fast): BRG16 = 1, BRGH = 1,
        ;     SPBRG = 0x10 -> Fosc / (4 * 17) ---
        bsf     BAUDCTL, BRG16
        clrf    SPBRGH
        movlw   0x10
        movwf   SPBRG
        movlw   0x24                    ; TXEN, BRGH, async
        movwf   TXSTA
        movlw   0x90                    ; SPEN, CREN
        movwf   RCSTA

        ; --- Timer0: the inter-byte gap timer. 8-bit, Fosc/4, prescale 1:8:
        ;     4 us per tick, overflow (TMR0IF) after 1.024 ms of silence.
        ;     Polled by the main loop, no interrupt. ---
        movlw   0xC2                    ; TMR0ON, 8-bit, internal, PSA on, 1:8
        movwf   T0CON

        ; --- Timer1: the command watchdog. Stopped (disarmed) until the first
        ;     command for this link: the duty is 0 until then anyway. ---
        if CMD_WATCHDOG_MS
        movlw   T1CON_WDT
        movwf   T1CON
        endif

        ; --- state ---
        movlw   ENCODER_RESET_H
        movwf   enc_h
        movlw   ENCODER_RESET_L
        movwf   enc_l
        clrf    latch_l
        clrf    rx_head
        clrf    rx_tail
        clrf    p_state
        clrf    p_mine
        clrf    adc_value
        clrf    adc_rest

        ; --- interrupts ---
        bsf     RCON, IPEN              ; two priority levels
        clrf    IPR1                    ; RCIP = ADIP = 0: receive and ADC low
        clrf    IPR2
        bcf     INTCON2, INTEDG0        ; INT0 on the FALLING edge of A
        bcf     INTCON2, TMR0IP
        movf    RCREG, W                ; flush anything received during set-up
        movf    RCREG, W
        bcf     PIR1, ADIF
        if CMD_WATCHDOG_MS
        bcf     PIR1, TMR1IF
        movlw   0x61                    ; RCIE, ADIE, TMR1IE (the watchdog)
        else
        movlw   0x60                    ; RCIE, ADIE
        endif
        movwf   PIE1
        bsf     ADCON0, GO              ; first conversion
        movlw   0xD0                    ; GIEH, GIEL, INT0IE (INT0IF cleared)
        movwf   INTCON

;------------------------------------------------------------------------------
; main - drain the receive buffer through the parser; keep the ADC busy.
;------------------------------------------------------------------------------
main:
        ; ADC: take a finished conversion here as well as in the ISR: gpsim 0.31
        ; does not raise the ADIF interrupt on the p18f1220 (observed), and
        ; taking it twice is harmless.
        btfsc   PIR1, ADIF
        rcall   adc_done
        ; After a conversion, rest a few passes, then start the next one.
        movf    adc_rest, F
        bz      main_rx
        decfsz  adc_rest, F
        bra     main_rx
        bsf     ADCON0, GO

main_rx:
        movf    rx_tail, W
        cpfseq  rx_head                 ; skip if empty (head == tail)
        bra     main_byte

        ; Buffer empty. If the line has been idle for a gap time while we are
        ; in the middle of a transaction, forget the partial transaction.
        if RESYNC
        btfss   INTCON, TMR0IF
        bra     main
        movf    p_state, F
        bz      main
        clrf    p_state                 ; back to "expect a command byte"
        endif
        bra     main

main_byte:
        addlw   RX_BUF                  ; rx_byte = buffer[tail]
        movwf   FSR1L
        clrf    FSR1H
        movff   INDF1, rx_byte
        incf    rx_tail, W
        andlw   RX_MASK
        movwf   rx_tail

        movf    p_state, W              ; dispatch on the parser state
        xorlw   P_DATA1
        bz      parse_data1
        movf    p_state, W
        xorlw   P_DATA2
        bz      parse_data2
        ; fall through: P_COMMAND

;------------------------------------------------------------------------------
; parse_command - a command byte. Follow its framing whatever its link.
;------------------------------------------------------------------------------
parse_command:
        clrf    p_mine                  ; p_mine = (cmd & 0xF0) == our link
        movf    rx_byte, W
        andlw   0xF0
        xorlw   MY_LINK_NIBBLE
        btfsc   STATUS, Z
        setf    p_mine
        movf    rx_byte, W
        andlw   0x0F
        movwf   p_op

        xorlw   OP_WRITE_PWM            ; ops 2 and 3: two data bytes follow,
        bz      expect_data             ; for every link
        movf    p_op, W
        xorlw   OP_WRITE_ENC
        bz      expect_data

        movf    p_mine, F               ; single-byte commands: only ours matter
        bz      main
        movf    p_op, W
        bz      op_read_enc_hi
        xorlw   OP_READ_ENC_LO
        bz      op_read_enc_lo
        movf    p_op, W
        xorlw   OP_READ_ADC
        bz      op_read_adc
        bra     main                    ; ops 5..15: ignored

expect_data:
        movlw   P_DATA1
        movwf   p_state
        bra     main

parse_data1:
        movff   rx_byte, p_data1
        movlw   P_DATA2
        movwf   p_state
        bra     main

parse_data2:
        clrf    p_state                 ; transaction complete either way
        movf    p_mine, F
        bz      main                    ; someone else's data: skipped
        movf    p_op, W
        xorlw   OP_WRITE_PWM
        bz      op_write_pwm
        bra     op_write_enc

;------------------------------------------------------------------------------
; op 0: latch the 16-bit count, send bits 15..8.
; Interrupts are held off for 4 cycles so the two bytes come from one count;
; an edge in that window stays pending in INT0IF and is counted right after.
;------------------------------------------------------------------------------
op_read_enc_hi:
        bcf     INTCON, GIEH
        movff   enc_l, latch_l
        movf    enc_h, W
        bsf     INTCON, GIEH
        rcall   send_byte
        WATCHDOG_REARM                  ; after the reply, so as not to delay it
        bra     main

; op 1: bits 7..0 of the count latched by the last op 0.
op_read_enc_lo:
        movf    latch_l, W
        rcall   send_byte
        WATCHDOG_REARM
        bra     main

; op 4: the latest AN0 conversion, top 8 bits (ADRESH, left-justified).
op_read_adc:
        movf    adc_value, W
        rcall   send_byte
        WATCHDOG_REARM
        bra     main

;------------------------------------------------------------------------------
; op 2: PWM. p_data1 = mag >> 2 -> CCPR1L; rx_byte = (mag & 3) | dir:
; bits 1..0 -> CCP1CON<5:4> (DC1B), bit 2 -> direction pin. The duty is taken
; as received (the PC clamps |PWM| to 900; 800 and above is full on).
;------------------------------------------------------------------------------
op_write_pwm:
        WATCHDOG_REARM                  ; first: a trip pending from the old
                                        ; period must not undo the new duty
        btfsc   rx_byte, PWM_DIR_BIT
        bsf     LATB, DIR_PIN
        btfss   rx_byte, PWM_DIR_BIT
        bcf     LATB, DIR_PIN
        swapf   rx_byte, W              ; (lo & 3) << 4
        andlw   0x30
        iorlw   0x0C                    ; keep PWM mode
        movff   p_data1, CCPR1L         ; both halves latch at the next period
        movwf   CCP1CON
        bra     main

;------------------------------------------------------------------------------
; op 3: preset the encoder count to (p_data1 << 8) | rx_byte, atomically.
;------------------------------------------------------------------------------
op_write_enc:
        WATCHDOG_REARM
        bcf     INTCON, GIEH
        movff   p_data1, enc_h
        movff   rx_byte, enc_l
        bsf     INTCON, GIEH
        bra     main

;------------------------------------------------------------------------------
; adc_done - a conversion finished: keep its top 8 bits, schedule the next.
; Called from the low ISR and from the main loop (uses WREG only).
;------------------------------------------------------------------------------
adc_done:
        bcf     PIR1, ADIF
        movff   ADRESH, adc_value       ; left-justified: the top 8 of 10 bits
        movlw   ADC_REST_PASSES
        movwf   adc_rest                ; main loop restarts after the rest
        return

        if CMD_WATCHDOG_MS
;------------------------------------------------------------------------------
; wdt_rearm - start a full watchdog period from now (main loop only).
; Timer1 is stopped while it is loaded: with RD16 = 0 a carry from TMR1L
; between the two writes would otherwise corrupt the count. If the period
; had already run out, the pending trip may still run in here (it stops the
; timer and zeroes the duty); the timer is then loaded and started anyway,
; and the caller applies its own command after this returns.
;------------------------------------------------------------------------------
wdt_rearm:
        bcf     T1CON, TMR1ON
        movlw   high WDT_RELOAD
        movwf   TMR1H
        movlw   low WDT_RELOAD
        movwf   TMR1L
        bcf     PIR1, TMR1IF
        bsf     T1CON, TMR1ON
        return

;------------------------------------------------------------------------------
; wdt_trip - the period ran out: stop the joint as "PWM 0" does (duty 0,
; direction low), and disarm until the next command (a stopped joint needs
; no second trip). Called from the low ISR (uses WREG only).
;------------------------------------------------------------------------------
wdt_trip:
        bcf     T1CON, TMR1ON
        bcf     PIR1, TMR1IF
        clrf    CCPR1L                  ; duty 0 from the next 100 us period
        movlw   0x0C                    ; PWM mode, DC1B = 0
        movwf   CCP1CON
        bcf     LATB, DIR_PIN
        return
        endif

;------------------------------------------------------------------------------
; send_byte - transmit WREG. The PC waits for each reply before its next
; command, so TXREG is normally free at once; otherwise wait for it.
;------------------------------------------------------------------------------
send_byte:
        btfss   PIR1, TXIF
        bra     send_byte
        movwf   TXREG
        return

        end
