/* board_pins.h: the robot's STM32F407 board, as its schematic wires it. The family's
 * drivers (firmware/boards/family/stm32f4) take everything board-specific from here: a
 * second STM32F4 board is a folder with its own board_pins.h and board.mk. The virtual
 * HIL (host/wmrtrack/hil/machine.py) wires its models from this file too, so what it
 * tests is this table, not a copy of it.
 *
 * One definition a line, `#define BOARD_<NAME> <value>`, a pin as PIN('<port>', <index>):
 * the HIL reads them so. The peripheral each pin belongs to is fixed by the family
 * (family.c): pick pins that carry it (datasheet DS8626, table 9; the alternate function
 * number is the peripheral's). docs/hardware.md has the table with the reasons. */
#ifndef BOARD_PINS_H
#define BOARD_PINS_H

#define BOARD_NAME          "stm32f407"
#define BOARD_HSE_HZ        8000000u        /* the crystal: 8 MHz */

#define BOARD_PWM_L         PIN('E', 9)     /* TIM1_CH1 to the left motor driver, 20 kHz */
#define BOARD_DIR_L         PIN('E', 10)    /* its direction, GPIO output, high = reverse */
#define BOARD_PWM_R         PIN('E', 11)    /* TIM1_CH2 to the right motor driver */
#define BOARD_DIR_R         PIN('E', 12)
#define BOARD_PWM_HZ        20000u

#define BOARD_ENC_L_A       PIN('A', 6)     /* TIM3_CH1, CH2: the left encoder */
#define BOARD_ENC_L_B       PIN('A', 7)
#define BOARD_ENC_R_A       PIN('B', 6)     /* TIM4_CH1, CH2: the right encoder */
#define BOARD_ENC_R_B       PIN('B', 7)

#define BOARD_I2C_SCL       PIN('B', 8)     /* I2C1 to the MPU-9150 */
#define BOARD_I2C_SDA       PIN('B', 9)

#define BOARD_LINK_TX       PIN('A', 9)     /* USART1: the host link (a USB-UART adapter or a radio) */
#define BOARD_LINK_RX       PIN('A', 10)
#define BOARD_LINK_BAUD     460800u         /* a STEP_RESULT every 10 ms takes 43 % of it (README: link budget) */

#define BOARD_UWB_TX        PIN('A', 2)     /* USART2: the UWB module */
#define BOARD_UWB_RX        PIN('A', 3)
#define BOARD_UWB_BAUD      115200u

#endif /* BOARD_PINS_H */
