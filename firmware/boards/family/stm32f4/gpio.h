/* gpio: pins of the STM32F4's GPIO ports (RM0090 8). A pin is one number naming its port
 * and its index, PIN('E', 9) for PE9, so that a board's pin table (board_pins.h) is one
 * line a pin and the family's drivers take any pin the board chooses. */
#ifndef GPIO_H
#define GPIO_H

#include <stdint.h>

#include "stm32f4_regs.h"

#define PIN(port, index) ((((uint32_t)(port) - (uint32_t)'A') << 4) | (uint32_t)(index))
#define PIN_PORT(pin)    ((uint32_t)(pin) >> 4)           /* 0 = A .. 8 = I */
#define PIN_INDEX(pin)   ((uint32_t)(pin) & 0xFu)
#define PIN_BIT(pin)     (1u << PIN_INDEX(pin))
/* GPIOA..GPIOI are 0x400 apart from GPIOA (RM0090 table 1); their clocks are bits 0..8
 * of RCC_AHB1ENR (7.3.10) */
#define PIN_GPIO(pin)    (GPIOA_BASE + 0x400u * PIN_PORT(pin))
#define PIN_CLOCK(pin)   (1u << PIN_PORT(pin))
STATIC_ASSERT(PIN_GPIO(PIN('B', 0)) == GPIOB_BASE && PIN_GPIO(PIN('E', 15)) == GPIOE_BASE,
              "RM0090 table 1: GPIO ports 0x400 apart");
STATIC_ASSERT(PIN_CLOCK(PIN('E', 0)) == RCC_AHB1ENR_GPIOEEN, "RM0090 7.3.10: GPIOEEN");

/* MODER = mode (GPIO_MODE_*), high speed; with GPIO_MODE_AF, alternate function af. */
void gpio_mode(uint32_t pin, uint32_t mode, uint32_t af);
/* Open-drain output stage (OTYPER): the pin drives low or floats (I2C). */
void gpio_open_drain(uint32_t pin);
/* Output level through BSRR (atomic: no read-modify-write of ODR). */
void gpio_write(uint32_t pin, int high);
/* Both pins low at once: one BSRR write when they share a port (the same instant; a
 * fault handler's writes are few), two otherwise. */
void gpio_clear_pair(uint32_t a, uint32_t b);
/* Input level (IDR): 1 high, 0 low. */
int gpio_read(uint32_t pin);

#endif /* GPIO_H */
