/* keystore: see keystore.h. */
#include "keystore.h"

#include "board.h"
#include "wmr_link.h"

extern const keystore_record_t key_record;      /* the linker script's: sector 11 */

int board_key_read(uint8_t *key)
{
    const keystore_record_t *r = &key_record;
    size_t i;
    if (r->magic != KEYSTORE_MAGIC
        || wmr_crc32c(0u, (const uint8_t *)r, sizeof r->magic + sizeof r->key) != r->crc) {
        return 0;
    }
    for (i = 0; i < sizeof r->key; ++i) {
        key[i] = r->key[i];
    }
    return 1;
}
