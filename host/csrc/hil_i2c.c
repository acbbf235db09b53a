/* hil_i2c: I2C1 of the virtual HIL as a master, and the devices on its bus (see
 * hil_cpu.h), after RM0090 27.3.3 (the master's transfers: START/SB, the address and
 * ADDR or AF, ADDR cleared by reading SR1 then SR2, transmit with TxE/BTF, receive with
 * RxNE/BTF and ACK/NACK per byte, STOP) and 27.6 (the registers); the InvenSense
 * MPU-9150 (register map RM-MPU-9150A-00) and the AKM AK8975 behind its bypass.
 *
 * A byte on the bus completes when the core next reads SR1 or SR2: reading DR starts
 * the next one, which then takes the ACK bit as it is when the core looks again (so an
 * ACK cleared or a STOP set before that applies to it, as the manual's procedures rely
 * on). The bus time itself is not modelled: the driver waits on flags, never on a clock.
 * The tests (tests/test_hil_models.py) hold it to the manuals through the host's
 * facades (host/wmrtrack/hil/stm32f4.py I2c, devices.py Mpu9150 and Ak8975). */
#include "hil_cpu.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

#define CR1_PE (1u << 0)
#define CR1_START (1u << 8)
#define CR1_STOP (1u << 9)
#define CR1_ACK (1u << 10)
#define CR1_SWRST (1u << 15)
#define CR1_UNMODELLED 0x00FAu      /* SMBUS, SMBTYPE, ENARP, ENPEC, ENGC, NOSTRETCH */
#define CR2_UNMODELLED 0x0F00u      /* ITERREN, ITEVTEN, ITBUFEN, DMAEN */
#define SR1_SB (1u << 0)
#define SR1_ADDR (1u << 1)
#define SR1_BTF (1u << 2)
#define SR1_RXNE (1u << 6)
#define SR1_TXE (1u << 7)
#define SR1_AF (1u << 10)
#define SR1_ERRORS_RC_W0 0xDF00u    /* the error flags software clears by writing 0 */

#define MPU_ADDRESS 0x68u
#define AK_ADDRESS 0x0Cu
#define DEV_NONE (-1)
#define DEV_MPU 0
#define DEV_AK 1

static uint32_t merge(uint32_t old, uint32_t value, uint32_t mask, uint32_t writable)
{
    return (old & ~(mask & writable)) | (value & mask & writable);
}

/* ---- the MPU-9150 (RM-MPU-9150A-00) ---------------------------------------------------------- */

/* GYRO_CONFIG FS_SEL 0..3 (4.5), ACCEL_CONFIG AFS_SEL 0..3 (4.6) */
static const double GYRO_LSB_PER_DPS[4] = {131.0, 65.5, 32.8, 16.4};
static const double ACCEL_LSB_PER_G[4] = {16384.0, 8192.0, 4096.0, 2048.0};

#define MPU_SMPLRT_DIV 0x19u
#define MPU_GYRO_CONFIG 0x1Bu
#define MPU_ACCEL_CONFIG 0x1Cu
#define MPU_INT_PIN_CFG 0x37u
#define MPU_DATA 0x3Bu              /* ACCEL_XOUT_H .. GYRO_ZOUT_L: 14 bytes */
#define MPU_READ_ONLY_END 0x61u     /* the sensor and external data, 0x3B .. 0x60 */
#define MPU_USER_CTRL 0x6Au
#define MPU_PWR_MGMT_1 0x6Bu
#define MPU_WHO_AM_I 0x75u

void hil_mpu_power_reset(hil_mpu_t *mpu)
{
    memset(mpu->regs, 0, sizeof mpu->regs);
    mpu->regs[MPU_PWR_MGMT_1] = 0x40u;        /* SLEEP */
    mpu->regs[MPU_WHO_AM_I] = 0x68u;
    mpu->pointer = 0u;
    mpu->first = 0u;
    mpu->read_from = mpu->read_count = 0u;
}

/* The nearest 16-bit value, ties to even (the host's round), saturated. */
static int16_t to_i16(double v)
{
    double r = nearbyint(v);
    return (int16_t)(r > 32767.0 ? 32767.0 : r < -32768.0 ? -32768.0 : r);
}

static void put_be16(uint8_t *p, int16_t v)
{
    p[0] = (uint8_t)((uint16_t)v >> 8);
    p[1] = (uint8_t)((uint16_t)v & 0xFFu);
}

int hil_mpu_sample(hil_mpu_t *mpu, const double gyro_dps[3], const double accel_g[3], double temp_c)
{
    double g, a;
    int i;
    for (i = 0; i < 3; ++i) {
        if (!isfinite(gyro_dps[i]) || !isfinite(accel_g[i])) {
            return -1;
        }
    }
    if (!isfinite(temp_c)) {
        return -1;
    }
    if (mpu->regs[MPU_PWR_MGMT_1] & 0x40u) {
        return 0;                              /* asleep: the data registers keep their values */
    }
    g = GYRO_LSB_PER_DPS[(mpu->regs[MPU_GYRO_CONFIG] >> 3) & 3u];
    a = ACCEL_LSB_PER_G[(mpu->regs[MPU_ACCEL_CONFIG] >> 3) & 3u];
    for (i = 0; i < 3; ++i) {
        put_be16(&mpu->regs[MPU_DATA + 2u * (uint32_t)i], to_i16(accel_g[i] * a));
        put_be16(&mpu->regs[MPU_DATA + 8u + 2u * (uint32_t)i], to_i16(gyro_dps[i] * g));
    }
    put_be16(&mpu->regs[MPU_DATA + 6u], to_i16((temp_c - 35.0) * 340.0));   /* TEMP_OUT (4.18) */
    mpu->samples += 1u;
    return 0;
}

void hil_mpu_start(hil_mpu_t *mpu, int write)
{
    mpu->first = write ? 1u : 0u;
    mpu->read_from = mpu->pointer;
    mpu->read_count = 0u;
}

int hil_mpu_write(hil_mpu_t *mpu, uint8_t byte)
{
    uint32_t reg = mpu->pointer;
    if (!mpu->present) {
        return 0;
    }
    if (mpu->first) {
        mpu->pointer = byte & 0x7Fu;
        mpu->first = 0u;
        return 1;
    }
    if (reg == MPU_PWR_MGMT_1 && (byte & 0x80u)) {   /* DEVICE_RESET */
        hil_mpu_power_reset(mpu);
        return 1;
    }
    if (reg != MPU_WHO_AM_I && !(reg >= MPU_DATA && reg < MPU_READ_ONLY_END)) {
        mpu->regs[reg] = byte;                 /* WHO_AM_I and the sensor data are read-only */
    }
    mpu->pointer = (reg + 1u) & 0x7Fu;
    return 1;
}

uint8_t hil_mpu_read(hil_mpu_t *mpu)
{
    uint8_t b = mpu->regs[mpu->pointer];
    mpu->pointer = (mpu->pointer + 1u) & 0x7Fu;
    mpu->read_count += 1u;
    return b;
}

void hil_mpu_stop(hil_mpu_t *mpu)
{
    if (!mpu->first && mpu->read_from == MPU_DATA && mpu->read_count >= 14u) {
        mpu->bursts += 1u;
    }
    mpu->read_count = 0u;
    mpu->first = 0u;
}

/* ---- the AK8975 (AKM datasheet) ---------------------------------------------------------------- */

#define AK_ST1 0x02u
#define AK_HXL 0x03u
#define AK_ST2 0x09u
#define AK_CNTL 0x0Au
#define AK_REGS 0x13u

void hil_ak_init(hil_ak_t *ak, const hil_mpu_t *mpu)
{
    memset(ak, 0, sizeof *ak);
    ak->regs[0x00] = 0x48u;                    /* WIA */
    ak->regs[0x01] = 0x9Au;                    /* INFO */
    ak->regs[0x10] = ak->regs[0x11] = ak->regs[0x12] = 128u;   /* ASAX..ASAZ: no adjustment */
    ak->mpu = mpu;
}

/* Behind the MPU-9150's bypass: INT_PIN_CFG I2C_BYPASS_EN with USER_CTRL I2C_MST_EN clear. */
int hil_ak_present(const hil_ak_t *ak)
{
    const hil_mpu_t *m = ak->mpu;
    return m != NULL && m->present && (m->regs[MPU_INT_PIN_CFG] & 0x02u) && !(m->regs[MPU_USER_CTRL] & 0x20u);
}

void hil_ak_start(hil_ak_t *ak, int write)
{
    ak->first = write ? 1u : 0u;
}

int hil_ak_write(hil_ak_t *ak, uint8_t byte)
{
    int i;
    if (ak->first) {
        ak->pointer = byte;
        ak->first = 0u;
        return 1;
    }
    if (ak->pointer == AK_CNTL) {
        ak->regs[AK_CNTL] = byte & 0x0Fu;
        if ((byte & 0x0Fu) == 1u) {            /* a single measurement: done at once */
            for (i = 0; i < 3; ++i) {          /* HXL..HZH, little-endian */
                uint16_t v = (uint16_t)(int16_t)ak->field[i];
                ak->regs[AK_HXL + 2u * (uint32_t)i] = (uint8_t)(v & 0xFFu);
                ak->regs[AK_HXL + 2u * (uint32_t)i + 1u] = (uint8_t)(v >> 8);
            }
            ak->regs[AK_ST1] |= 1u;            /* DRDY */
            ak->regs[AK_CNTL] = 0u;            /* back to power-down */
            ak->measurements += 1u;
        }
    }
    ak->pointer += 1u;
    return 1;
}

uint8_t hil_ak_read(hil_ak_t *ak)
{
    uint32_t p = ak->pointer < AK_REGS ? ak->pointer : 0u;
    uint8_t b = ak->regs[p];
    if (p >= AK_HXL && p <= AK_ST2) {
        ak->regs[AK_ST1] &= (uint8_t)~1u;      /* reading the data or ST2 clears DRDY */
    }
    if (p == AK_ST2) {
        ak->data_reads += 1u;
    }
    ak->pointer += 1u;
    return b;
}

void hil_ak_stop(hil_ak_t *ak)
{
    ak->first = 0u;
}

/* ---- the bus ------------------------------------------------------------------------------------ */

void hil_i2c_scl_edge(hil_i2c_bus_t *bus, int level)
{
    if (level && bus->sda_held) {              /* a rising edge clocks the holding device */
        bus->scl_pulses += 1u;
        if (bus->scl_pulses >= bus->sda_release_clocks) {
            bus->sda_held = 0u;
        }
    }
}

static int device_at(const hil_i2c_bus_t *bus, uint32_t address)
{
    if (bus == NULL) {
        return DEV_NONE;
    }
    if (bus->mpu != NULL && address == MPU_ADDRESS && bus->mpu->present) {
        return DEV_MPU;
    }
    if (bus->ak != NULL && address == AK_ADDRESS && hil_ak_present(bus->ak)) {
        return DEV_AK;
    }
    return DEV_NONE;
}

static void dev_start(hil_i2c_t *i, int write)
{
    if (i->dev == DEV_MPU) {
        hil_mpu_start(i->bus->mpu, write);
    } else if (i->dev == DEV_AK) {
        hil_ak_start(i->bus->ak, write);
    }
}

static int dev_write(hil_i2c_t *i, uint8_t byte)
{
    return i->dev == DEV_MPU ? hil_mpu_write(i->bus->mpu, byte) : hil_ak_write(i->bus->ak, byte);
}

static uint8_t dev_read(hil_i2c_t *i)
{
    return i->dev == DEV_MPU ? hil_mpu_read(i->bus->mpu) : hil_ak_read(i->bus->ak);
}

static void dev_stop(hil_i2c_t *i)
{
    if (i->dev == DEV_MPU) {
        hil_mpu_stop(i->bus->mpu);
    } else if (i->dev == DEV_AK) {
        hil_ak_stop(i->bus->ak);
    }
}

/* ---- I2C1 (RM0090 27) ---------------------------------------------------------------------------- */

void hil_i2c_reset(hil_i2c_t *i)
{
    i->cr1 = i->cr2 = i->oar1 = i->oar2 = i->ccr = i->fltr = 0u;
    i->trise = 0x0002u;
    i->sr1 = i->dr = 0u;
    i->msl = i->tra = 0u;
    i->dev = DEV_NONE;
    i->rx_shift = -1;
    i->rx_busy = i->stop_pending = i->sr1_read = 0u;
    i->refused = HIL_I2C_REFUSED_NONE;
}

static void stop_transfer(hil_i2c_t *i)
{
    dev_stop(i);
    i->dev = DEV_NONE;
    i->msl = i->tra = 0u;
    i->stop_pending = 0u;
    i->cr1 &= ~CR1_STOP;                       /* cleared by hardware once generated */
    i->rx_busy = 0u;
}

static void start_condition(hil_i2c_t *i)
{
    if (i->bus != NULL && i->bus->sda_held) {
        return;                                /* the bus is busy: the START waits */
    }
    i->cr1 &= ~CR1_START;                      /* cleared when generated */
    dev_stop(i);                               /* a repeated START ends the device's transfer */
    i->dev = DEV_NONE;
    i->msl = 1u;
    i->sr1 |= SR1_SB;
    i->rx_busy = 0u;
    i->rx_shift = -1;
}

static void address_phase(hil_i2c_t *i, uint8_t byte)
{
    int dev = i->routed ? device_at(i->bus, (uint32_t)byte >> 1) : DEV_NONE;
    i->sr1 &= ~SR1_SB;
    if (dev == DEV_NONE) {
        i->sr1 |= SR1_AF;                      /* nobody acknowledged */
        return;
    }
    i->dev = dev;
    i->tra = (byte & 1u) ? 0u : 1u;
    dev_start(i, !(byte & 1u));
    i->sr1 |= SR1_ADDR;
}

/* Complete what is in flight on the bus (the core looks at SR1 or SR2). */
static void progress(hil_i2c_t *i)
{
    if (!i->msl || i->tra || i->dev == DEV_NONE) {
        return;
    }
    if (i->rx_busy && i->rx_shift < 0) {
        uint8_t byte = dev_read(i);
        int ack = (i->cr1 & CR1_ACK) && !i->stop_pending;
        i->rx_busy = 0u;
        if (i->sr1 & SR1_RXNE) {
            i->rx_shift = byte;
            i->sr1 |= SR1_BTF;
        } else {
            i->dr = byte;
            i->sr1 |= SR1_RXNE;
        }
        if (ack) {
            i->rx_busy = 1u;                   /* the device sends the next byte */
        } else if ((i->cr1 & CR1_STOP) || i->stop_pending) {
            stop_transfer(i);
        }
    }
}

int hil_i2c_read(hil_i2c_t *i, uint32_t offset, uint32_t *value)
{
    uint32_t v;
    switch (offset) {
    case 0x00u: *value = i->cr1; return 1;
    case 0x04u: *value = i->cr2; return 1;
    case 0x08u: *value = i->oar1; return 1;
    case 0x0Cu: *value = i->oar2; return 1;
    case 0x10u:
        v = i->dr;
        if (i->sr1 & SR1_RXNE) {
            i->sr1 &= ~SR1_RXNE;
            if (i->rx_shift >= 0) {            /* the byte behind moves up */
                i->dr = (uint32_t)i->rx_shift;
                i->rx_shift = -1;
                i->sr1 = (i->sr1 & ~SR1_BTF) | SR1_RXNE;
                if (!i->rx_busy && (i->cr1 & CR1_ACK) && !i->stop_pending && i->dev != DEV_NONE) {
                    i->rx_busy = 1u;
                } else if (i->cr1 & CR1_STOP) {
                    stop_transfer(i);
                }
            }
        }
        *value = v;
        return 1;
    case 0x14u:
        progress(i);
        i->sr1_read = i->sr1;
        *value = i->sr1;
        return 1;
    case 0x18u:
        progress(i);
        v = i->msl | ((i->msl || (i->bus != NULL && i->bus->sda_held)) ? 1u << 1 : 0u) | (i->tra << 2);
        if (i->sr1_read & SR1_ADDR) {          /* SR1 then SR2: ADDR cleared */
            i->sr1 &= ~SR1_ADDR;
            if (i->tra) {
                i->sr1 |= SR1_TXE;
            } else {
                i->rx_busy = 1u;               /* the first byte comes */
            }
        }
        i->sr1_read = 0u;
        *value = v;
        return 1;
    case 0x1Cu: *value = i->ccr; return 1;
    case 0x20u: *value = i->trise; return 1;
    case 0x24u: *value = i->fltr; return 1;
    default:
        i->refused = HIL_I2C_REFUSED_REGISTER;
        return 0;
    }
}

int hil_i2c_write(hil_i2c_t *i, uint32_t offset, uint32_t value, uint32_t mask)
{
    uint32_t cr;
    switch (offset) {
    case 0x00u:
        cr = merge(i->cr1, value, mask, 0xBFFBu);
        if (cr & CR1_SWRST) {                  /* every register back to reset */
            hil_i2c_reset(i);
            i->cr1 = CR1_SWRST;
            return 1;
        }
        if (cr & CR1_UNMODELLED) {
            i->refused = HIL_I2C_REFUSED_CR1;
            return 0;
        }
        i->cr1 = cr;
        if (!(cr & CR1_PE)) {
            i->sr1 = 0u;
            i->msl = 0u;
            return 1;
        }
        if (cr & CR1_START) {
            start_condition(i);
        }
        if (cr & CR1_STOP) {
            if (i->tra || i->dev == DEV_NONE) {
                stop_transfer(i);              /* transmitter: after the byte in flight (none: now) */
            } else {
                i->stop_pending = 1u;          /* receiver: after the byte being received */
            }
        }
        return 1;
    case 0x04u:
        cr = merge(i->cr2, value, mask, 0x1F3Fu);
        if (cr & CR2_UNMODELLED) {
            i->refused = HIL_I2C_REFUSED_CR2;
            return 0;
        }
        i->cr2 = cr;
        return 1;
    case 0x08u: i->oar1 = merge(i->oar1, value, mask, 0xFFFFFFFFu); return 1;
    case 0x0Cu: i->oar2 = merge(i->oar2, value, mask, 0xFFFFFFFFu); return 1;
    case 0x10u:
        if ((i->sr1 & SR1_SB) && (i->sr1_read & SR1_SB)) {
            address_phase(i, (uint8_t)(value & 0xFFu));
        } else if (i->msl && i->tra && i->dev != DEV_NONE) {
            i->sr1 &= ~SR1_BTF;
            if (!dev_write(i, (uint8_t)(value & 0xFFu))) {
                i->sr1 |= SR1_AF;
            }
            i->sr1 |= SR1_TXE | SR1_BTF;       /* sent, and the data register empty */
        }
        i->sr1_read = 0u;
        return 1;
    case 0x14u:
        i->sr1 &= value | ~(mask & SR1_ERRORS_RC_W0);
        return 1;
    case 0x1Cu: i->ccr = merge(i->ccr, value, mask, 0xCFFFu); return 1;
    case 0x20u: i->trise = merge(i->trise, value, mask, 0x3Fu); return 1;
    case 0x24u: i->fltr = merge(i->fltr, value, mask, 0x1Fu); return 1;
    default:
        i->refused = HIL_I2C_REFUSED_REGISTER;
        return 0;
    }
}
