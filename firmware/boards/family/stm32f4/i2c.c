/* i2c: see i2c.h. */
#include "i2c.h"

#include "clock.h"
#include "gpio.h"
#include "stm32f4_regs.h"

/* A wait for a status bit: a byte takes 22.5 us at 400 kHz; 4000 polls (about 200 us at
 * 168 MHz) cover a few, so a dead bus costs a fiftieth of a period, not most of it. */
#define I2C_TIMEOUT 4000u

static int i2c_wait(uint32_t mask)
{
    return wait_bounded(&I2C_SR1(I2C1_BASE), mask, I2C_TIMEOUT);
}

void i2c_recover_and_init(uint32_t scl, uint32_t sda, uint32_t pclk1_hz)
{
    int i;
    uint32_t mhz = pclk1_hz / 1000000u;
    gpio_mode(scl, GPIO_MODE_OUTPUT, 0u);
    gpio_open_drain(scl);
    gpio_open_drain(sda);
    for (i = 0; i < 9 && !gpio_read(sda); ++i) {
        uint32_t n;
        gpio_write(scl, 0);
        for (n = 0; n < 200u; ++n) {
            __asm__ volatile("nop");
        }
        gpio_write(scl, 1);
        for (n = 0; n < 200u; ++n) {
            __asm__ volatile("nop");
        }
    }
    gpio_mode(scl, GPIO_MODE_AF, GPIO_AF_I2C1);
    gpio_mode(sda, GPIO_MODE_AF, GPIO_AF_I2C1);
    I2C_CR1(I2C1_BASE) = I2C_CR1_SWRST;
    I2C_CR1(I2C1_BASE) = 0u;
    I2C_CR2(I2C1_BASE) = mhz;                               /* FREQ: APB1 in MHz */
    I2C_CCR(I2C1_BASE) = I2C_CCR_FS | ((pclk1_hz + 600000u) / 1200000u);   /* duty 2:1: 3 x CCR per bit */
    I2C_TRISE(I2C1_BASE) = (mhz * 3u) / 10u + 1u;           /* 300 ns (fast mode) x APB1 + 1 */
    I2C_CR1(I2C1_BASE) = I2C_CR1_PE;
}

static int i2c_start(uint8_t addr_rw)
{
    (void)I2C_SR1(I2C1_BASE);
    I2C_CR1(I2C1_BASE) |= I2C_CR1_START;
    if (!i2c_wait(I2C_SR1_SB)) {
        return 0;
    }
    I2C_DR(I2C1_BASE) = addr_rw;
    if (!i2c_wait(I2C_SR1_ADDR | I2C_SR1_AF) || (I2C_SR1(I2C1_BASE) & I2C_SR1_AF)) {
        I2C_CR1(I2C1_BASE) |= I2C_CR1_STOP;
        return 0;
    }
    (void)I2C_SR2(I2C1_BASE);
    return 1;
}

int i2c_write_reg(uint8_t dev, uint8_t reg, uint8_t value)
{
    if (!i2c_start((uint8_t)(dev << 1))) {
        return 0;
    }
    I2C_DR(I2C1_BASE) = reg;
    if (!i2c_wait(I2C_SR1_TXE)) {
        return 0;
    }
    I2C_DR(I2C1_BASE) = value;
    if (!i2c_wait(I2C_SR1_BTF)) {
        return 0;
    }
    I2C_CR1(I2C1_BASE) |= I2C_CR1_STOP;
    return 1;
}

int i2c_read_regs(uint8_t dev, uint8_t reg, uint8_t *out, uint32_t n)
{
    uint32_t i;
    if (!i2c_start((uint8_t)(dev << 1))) {
        return 0;
    }
    I2C_DR(I2C1_BASE) = reg;
    if (!i2c_wait(I2C_SR1_BTF)) {
        return 0;
    }
    I2C_CR1(I2C1_BASE) |= I2C_CR1_ACK;
    if (!i2c_start((uint8_t)((dev << 1) | 1u))) {
        return 0;
    }
    for (i = 0; i < n; ++i) {
        if (i + 1u == n) {
            I2C_CR1(I2C1_BASE) = (I2C_CR1(I2C1_BASE) & ~I2C_CR1_ACK) | I2C_CR1_STOP;
        }
        if (!i2c_wait(I2C_SR1_RXNE)) {
            return 0;
        }
        out[i] = (uint8_t)I2C_DR(I2C1_BASE);
    }
    return 1;
}
