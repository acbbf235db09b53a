/* gpio: see gpio.h. */
#include "gpio.h"

void gpio_mode(uint32_t pin, uint32_t mode, uint32_t af)
{
    uint32_t port = PIN_GPIO(pin), n = PIN_INDEX(pin);
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(0x3u << (2u * n))) | (mode << (2u * n));
    GPIO_OSPEEDR(port) |= 0x2u << (2u * n);
    if (mode == GPIO_MODE_AF) {
        if (n < 8u) {
            GPIO_AFRL(port) = (GPIO_AFRL(port) & ~(0xFu << (4u * n))) | (af << (4u * n));
        } else {
            GPIO_AFRH(port) = (GPIO_AFRH(port) & ~(0xFu << (4u * (n - 8u)))) | (af << (4u * (n - 8u)));
        }
    }
}

void gpio_open_drain(uint32_t pin)
{
    GPIO_OTYPER(PIN_GPIO(pin)) |= PIN_BIT(pin);
}

void gpio_write(uint32_t pin, int high)
{
    GPIO_BSRR(PIN_GPIO(pin)) = high ? PIN_BIT(pin) : (PIN_BIT(pin) << 16);
}

void gpio_clear_pair(uint32_t a, uint32_t b)
{
    uint32_t same_port = PIN_PORT(a) == PIN_PORT(b);
    if (!same_port) {
        GPIO_BSRR(PIN_GPIO(a)) = PIN_BIT(a) << 16;
    }
    GPIO_BSRR(PIN_GPIO(b)) = (PIN_BIT(b) | (same_port ? PIN_BIT(a) : 0u)) << 16;
}

int gpio_read(uint32_t pin)
{
    return (GPIO_IDR(PIN_GPIO(pin)) & PIN_BIT(pin)) != 0u;
}
