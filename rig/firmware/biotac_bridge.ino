// BioTac -> USB serial bridge emitting the hapctl bridge frame (docs/biotac-bridge.md).
//
// *** REFERENCE SKETCH, NOT TESTED HERE: no BioTac or microcontroller was available to the
// *** project. Check every SPI detail below against SynTouch's BioTac product manual (SPI mode,
// *** clock, command words, inter-word delays, data decoding) before connecting a sensor.
//
// Target: Teensy 4.x (native USB, so the baud rate is ignored and opening the port does not
// reset the board) or any Arduino with hardware SPI. One BioTac, chip select on BT_CS.
//
// Every 10 ms: sample the 19 impedance electrodes (and, if EXTRAS is 1, PDC, TAC and TDC),
// stamp the end of the scan with a 64-bit microsecond clock, send one frame:
//   A5 5A | version 1 | flags | seq u32 | t_device_us u64 | 19 x u16 | [3 x u16] | CRC-16 u16
// little-endian, CRC-16/CCITT-FALSE over the bytes from the version to the last data byte.
// Nothing else is ever printed on the port.

#include <SPI.h>

#define BT_CS 10
#define EXTRAS 1            // 1: send pdc, tac, tdc too (flags bit 0)
#define PERIOD_US 10000UL   // 100 frames per second
#define SPI_HZ 4400000UL    // BioTac SPI clock (check the manual)
#define AFTER_COMMAND_US 50 // wait between a sampling command and reading its result

// BioTac channel numbers: PAC 0, PDC 1, TAC 2, TDC 3, electrodes 1..19 are 17..35.
static const uint8_t ELECTRODE_CH[19] = {17, 18, 19, 20, 21, 22, 23, 24, 25, 26,
                                         27, 28, 29, 30, 31, 32, 33, 34, 35};
static const uint8_t EXTRA_CH[3] = {1, 2, 3};  // pdc, tac, tdc

static uint32_t seq = 0;
static uint32_t last_micros = 0;
static uint64_t micros_high = 0;

// A 64-bit microsecond clock from the 32-bit micros() (call at least every 70 minutes).
static uint64_t micros64() {
  uint32_t now = micros();
  if (now < last_micros) micros_high += (1ULL << 32);
  last_micros = now;
  return micros_high | now;
}

// The command byte: 1, channel in bits 6..1, odd parity in bit 0.
static uint8_t command_byte(uint8_t channel) {
  uint8_t b = 0x80 | (uint8_t)(channel << 1);
  uint8_t ones = 0;
  for (uint8_t v = b; v; v >>= 1) ones += v & 1;
  if ((ones & 1) == 0) b |= 1;
  return b;
}

static uint16_t transfer_word(uint8_t hi, uint8_t lo, uint8_t *rx_hi, uint8_t *rx_lo) {
  digitalWrite(BT_CS, LOW);
  *rx_hi = SPI.transfer(hi);
  *rx_lo = SPI.transfer(lo);
  digitalWrite(BT_CS, HIGH);
  return ((uint16_t)*rx_hi << 8) | *rx_lo;
}

// Sample one channel: send the sampling command, wait, clock out the 12-bit result.
static uint16_t sample(uint8_t channel) {
  uint8_t a, b;
  transfer_word(command_byte(channel), 0x01, &a, &b);
  delayMicroseconds(AFTER_COMMAND_US);
  transfer_word(0x01, 0x00, &a, &b);  // dummy word while reading
  // each received byte carries 7 data bits and a parity bit in bit 0 (check the manual)
  uint16_t value = ((uint16_t)(a >> 1) << 5) | (b >> 3);
  return value & 0x0FFF;
}

static uint16_t crc16_ccitt_false(const uint8_t *p, size_t n) {
  uint16_t crc = 0xFFFF;
  while (n--) {
    crc ^= (uint16_t)(*p++) << 8;
    for (uint8_t k = 0; k < 8; k++) crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

static size_t put_u16(uint8_t *p, uint16_t v) { p[0] = v & 0xFF; p[1] = v >> 8; return 2; }
static size_t put_u32(uint8_t *p, uint32_t v) { for (int i = 0; i < 4; i++) p[i] = (v >> (8 * i)) & 0xFF; return 4; }
static size_t put_u64(uint8_t *p, uint64_t v) { for (int i = 0; i < 8; i++) p[i] = (v >> (8 * i)) & 0xFF; return 8; }

void setup() {
  pinMode(BT_CS, OUTPUT);
  digitalWrite(BT_CS, HIGH);
  SPI.begin();
  SPI.beginTransaction(SPISettings(SPI_HZ, MSBFIRST, SPI_MODE0));
  Serial.begin(1000000);
}

void loop() {
  static uint32_t next = micros();
  while ((int32_t)(micros() - next) < 0) {
  }
  next += PERIOD_US;

  uint16_t electrodes[19];
  for (int i = 0; i < 19; i++) electrodes[i] = sample(ELECTRODE_CH[i]);
  uint64_t t_us = micros64();  // the end of the 19-electrode scan
  uint16_t extras[3];
  if (EXTRAS) for (int i = 0; i < 3; i++) extras[i] = sample(EXTRA_CH[i]);

  uint8_t frame[62];
  size_t n = 0;
  frame[n++] = 0xA5;
  frame[n++] = 0x5A;
  frame[n++] = 1;                  // version
  frame[n++] = EXTRAS ? 0x01 : 0x00;  // flags
  n += put_u32(frame + n, seq++);
  n += put_u64(frame + n, t_us);
  for (int i = 0; i < 19; i++) n += put_u16(frame + n, electrodes[i]);
  if (EXTRAS) for (int i = 0; i < 3; i++) n += put_u16(frame + n, extras[i]);
  n += put_u16(frame + n, crc16_ccitt_false(frame + 2, n - 2));
  Serial.write(frame, n);
}
