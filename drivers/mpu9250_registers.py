"""MPU-9250 register addresses, bits and datasheet tables (RM-MPU-9250A-00 rev 1.4/1.6, PS-MPU-9250A-01).

Names follow the register map. Where a value comes from elsewhere, the comment beside it says from where: PX4's
MPU-9250 driver (InvenSense_MPU9250_registers.hpp), ArduPilot's Invensense driver (the WHO_AM_I values), the
register-map DLPF table as quoted by the copterust/mpu9250 crate.
"""

from __future__ import annotations

# --- identity: 7-bit address by the AD0 pin; WHO_AM_I (0x75) by part (ArduPilot MPU_WHOAMI_*) -----------
ADDRESS_AD0_LOW = 0x68
ADDRESS_AD0_HIGH = 0x69
WHO_AM_I_MPU9250 = 0x71
WHO_AM_I_MPU9255 = 0x73
WHO_AM_I_MPU6500 = 0x70  # same accel/gyro die, no AK8963 magnetometer

# --- registers ---------------------------------------------------------------------------------------------
SELF_TEST_X_GYRO = 0x00
XG_OFFSET_H = 0x13
SMPLRT_DIV = 0x19
CONFIG = 0x1A
GYRO_CONFIG = 0x1B
ACCEL_CONFIG = 0x1C
ACCEL_CONFIG2 = 0x1D
LP_ACCEL_ODR = 0x1E
WOM_THR = 0x1F
FIFO_EN = 0x23
I2C_MST_CTRL = 0x24
I2C_MST_STATUS = 0x36
INT_PIN_CFG = 0x37
INT_ENABLE = 0x38
INT_STATUS = 0x3A
ACCEL_XOUT_H = 0x3B  # 0x3B..0x48: AX AY AZ TEMP GX GY GZ, each a big-endian int16 (not SMBus word order)
TEMP_OUT_H = 0x41
GYRO_XOUT_H = 0x43
GYRO_ZOUT_L = 0x48
EXT_SENS_DATA_00 = 0x49
EXT_SENS_DATA_23 = 0x60
SIGNAL_PATH_RESET = 0x68
USER_CTRL = 0x6A
PWR_MGMT_1 = 0x6B
PWR_MGMT_2 = 0x6C
FIFO_COUNTH = 0x72
FIFO_COUNTL = 0x73
FIFO_R_W = 0x74
WHO_AM_I = 0x75
XA_OFFSET_H = 0x77

# --- bits ------------------------------------------------------------------------------------------------
PWR_MGMT_1_H_RESET = 0x80
PWR_MGMT_1_SLEEP = 0x40
PWR_MGMT_1_CYCLE = 0x20
PWR_MGMT_1_CLKSEL_MASK = 0x07
PWR_MGMT_1_CLKSEL_PLL = 0x01  # "auto-select PLL when ready" (PX4: needed for full gyro performance)

CONFIG_FIFO_MODE = 0x40
CONFIG_DLPF_CFG_MASK = 0x07

GYRO_CONFIG_SELF_TEST_MASK = 0xE0
GYRO_CONFIG_FS_SEL_SHIFT = 3
GYRO_CONFIG_FS_SEL_MASK = 0x18
GYRO_CONFIG_FCHOICE_B_MASK = 0x03  # must be 00 for the DLPF (and SMPLRT_DIV) to act

ACCEL_CONFIG_SELF_TEST_MASK = 0xE0
ACCEL_CONFIG_FS_SEL_SHIFT = 3
ACCEL_CONFIG_FS_SEL_MASK = 0x18

ACCEL_CONFIG2_FCHOICE_B = 0x08
ACCEL_CONFIG2_A_DLPF_CFG_MASK = 0x07

INT_PIN_CFG_LATCH_INT_EN = 0x20
INT_PIN_CFG_INT_ANYRD_2CLEAR = 0x10
INT_PIN_CFG_BYPASS_EN = 0x02

INT_ENABLE_RAW_RDY_EN = 0x01
INT_STATUS_RAW_DATA_RDY_INT = 0x01

USER_CTRL_I2C_MST_EN = 0x20

# Reset values: "0x00 for all registers other than Register 107 (0x01) Power Management 1 and Register 117
# (0x71) WHO_AM_I" (register map §3). So after H_RESET the chip is awake (SLEEP=0) with CLKSEL=1.
PWR_MGMT_1_RESET_VALUE = 0x01

# "Start-up time for register read/write from power-up: 11 ms typ, 100 ms max" (PS-MPU-9250A-01 §3.4.2).
STARTUP_TYPICAL_S = 0.011
STARTUP_MAX_S = 0.100

# --- full scale and sensitivity: 32768 / full scale, the datasheet sensitivity scale factors ----------------
GYRO_FS_SEL_BY_DPS: dict[int, int] = {250: 0, 500: 1, 1000: 2, 2000: 3}
GYRO_LSB_PER_DPS: tuple[float, float, float, float] = (131.0, 65.5, 32.8, 16.4)  # by GYRO_FS_SEL
ACCEL_FS_SEL_BY_G: dict[int, int] = {2: 0, 4: 1, 8: 2, 16: 3}
ACCEL_LSB_PER_G: tuple[float, float, float, float] = (16384.0, 8192.0, 4096.0, 2048.0)  # by ACCEL_FS_SEL

STANDARD_GRAVITY_MPS2 = 9.80665  # 1 g of the accelerometer scale

# --- temperature (PX4 TEMPERATURE_SENSITIVITY / OFFSET; PS-MPU-9250A-01 §3.4.2) --------------------------
TEMP_SENSITIVITY_LSB_PER_C = 333.87
TEMP_OFFSET_C = 21.0  # TEMP_OUT = 0 at 21 degC

# --- DLPF with FCHOICE = 11 (register map p. 13; the MPU-6050 table, 260/256 Hz, is not this chip's) -------
GYRO_DLPF_BW_HZ: tuple[float, ...] = (250.0, 184.0, 92.0, 41.0, 20.0, 10.0, 5.0, 3600.0)  # by DLPF_CFG
GYRO_DLPF_RATE_HZ: tuple[float, ...] = (8000.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 8000.0)
ACCEL_DLPF_BW_HZ: tuple[float, ...] = (218.1, 218.1, 99.0, 44.8, 21.2, 10.2, 5.05, 420.0)  # by A_DLPF_CFG
# FCHOICE_B = x1: 8800 Hz at 32 kHz; = 10: 3600 Hz at 32 kHz; ACCEL_FCHOICE_B = 1: ~1046 Hz at 4 kHz.
GYRO_FCHOICE_B_X1_BW_HZ = 8800.0
GYRO_FCHOICE_B_10_BW_HZ = 3600.0
GYRO_FCHOICE_B_RATE_HZ = 32000.0
ACCEL_FCHOICE_B_BW_HZ = 1046.0

INTERNAL_RATE_HZ = 1000.0  # SMPLRT_DIV divides this (only when FCHOICE=11 and 0 < DLPF_CFG < 7)

BURST_LENGTH = 15  # INT_STATUS + 14 data bytes from 0x3A in one transaction (<= 32 B: one SMBus block read)
