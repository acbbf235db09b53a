/* i2c: I2C1 of the STM32F4 (RM0090 27) as a 400 kHz master, polled with every wait
 * bounded, and the release of a bus a slave holds (SDA low after a reset mid-transfer). */
#ifndef I2C_H
#define I2C_H

#include <stdint.h>

/* Release the bus (SCL clocked as GPIO up to nine times while SDA stays low), then give
 * the pins to I2C1 at 400 kHz from APB1's pclk1_hz. scl, sda: PIN()s of I2C1. */
void i2c_recover_and_init(uint32_t scl, uint32_t sda, uint32_t pclk1_hz);

/* One register of the device at 7-bit address dev: 1 when the device acknowledged all. */
int i2c_write_reg(uint8_t dev, uint8_t reg, uint8_t value);

/* n registers from reg on (the device's auto-increment): 1 when all n bytes came. */
int i2c_read_regs(uint8_t dev, uint8_t reg, uint8_t *out, uint32_t n);

#endif /* I2C_H */
