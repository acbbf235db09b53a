/* mpu9150: the MPU-9150 (its register map RM-MPU-9150A-00) on I2C1 and, behind its
 * auxiliary-bus bypass, its AK8975 magnetometer (the AK8975 datasheet). */
#ifndef MPU9150_H
#define MPU9150_H

#include <stdint.h>

#define MPU9150_ADDR 0x68u
#define AK8975_ADDR  0x0Cu          /* answers once the MPU-9150's bypass is on */

/* WHO_AM_I (0x75) must read 0x68; wake on the X gyro PLL (PWR_MGMT_1 0x6B = 0x01), 100 Hz
 * (SMPLRT_DIV 0x19 = 9 at 1 kHz), 42 Hz DLPF (CONFIG 0x1A = 3), +-500 deg/s (GYRO_CONFIG
 * 0x1B = FS_SEL 1), the auxiliary bus bypassed onto ours (INT_PIN_CFG 0x37 =
 * I2C_BYPASS_EN). 1 when every write was acknowledged. */
int mpu9150_init(void);

/* One burst read of ACCEL_XOUT_H (0x3B) .. GYRO_ZOUT_L (0x48): accelerometer,
 * temperature and gyro sampled together into out[14]. */
int mpu9150_read_burst(uint8_t out[14]);
#define MPU9150_BURST_GYRO_ZOUT_H 12u    /* registers 0x47, 0x48 */

/* WIA (0x00) must read 0x48, then the first single measurement started (CNTL 0x0A = 1;
 * it takes 7.3 ms at most, so one started each period is ready the next). */
int ak8975_init(void);

/* ST1 (0x02): 1 when the started measurement is ready (DRDY); 0 when not, or no answer. */
int ak8975_ready(void);

/* HXL..ST2 (0x03 .. 0x09) into out[7] (reading ST2 ends the measurement), and the next
 * measurement started: 1 when both went through. ST2 (out[6]) tells a valid one. */
int ak8975_take(uint8_t out[7]);
#define AK8975_ST2_INVALID 0x0Cu         /* DERR (data error) or HOFL (overflow) */

#endif /* MPU9150_H */
