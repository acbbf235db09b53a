/* mpu9150: see mpu9150.h. */
#include "mpu9150.h"

#include "i2c.h"

int mpu9150_init(void)
{
    uint8_t who = 0u;
    return i2c_read_regs(MPU9150_ADDR, 0x75u, &who, 1u) && who == 0x68u && i2c_write_reg(MPU9150_ADDR, 0x6Bu, 0x01u)
           && i2c_write_reg(MPU9150_ADDR, 0x19u, 9u) && i2c_write_reg(MPU9150_ADDR, 0x1Au, 3u)
           && i2c_write_reg(MPU9150_ADDR, 0x1Bu, 0x08u) && i2c_write_reg(MPU9150_ADDR, 0x37u, 0x02u);
}

int mpu9150_read_burst(uint8_t out[14])
{
    return i2c_read_regs(MPU9150_ADDR, 0x3Bu, out, 14u);
}

int ak8975_init(void)
{
    uint8_t wia = 0u;
    return i2c_read_regs(AK8975_ADDR, 0x00u, &wia, 1u) && wia == 0x48u && i2c_write_reg(AK8975_ADDR, 0x0Au, 0x01u);
}

int ak8975_ready(void)
{
    uint8_t st1 = 0u;
    return i2c_read_regs(AK8975_ADDR, 0x02u, &st1, 1u) && (st1 & 0x01u);
}

int ak8975_take(uint8_t out[7])
{
    return i2c_read_regs(AK8975_ADDR, 0x03u, out, 7u) && i2c_write_reg(AK8975_ADDR, 0x0Au, 0x01u);
}
