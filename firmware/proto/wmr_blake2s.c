/* wmr_blake2s: see wmr_blake2s.h. RFC 7693 sections 2 and 3, for BLAKE2s. */
#include "wmr_blake2s.h"

/* RFC 7693 2.6: the initialisation vector (SHA-256's) */
static const uint32_t IV[8] = {
    0x6A09E667u, 0xBB67AE85u, 0x3C6EF372u, 0xA54FF53Au,
    0x510E527Fu, 0x9B05688Cu, 0x1F83D9ABu, 0x5BE0CD19u,
};

/* RFC 7693 2.7: the message schedule of the ten rounds */
static const uint8_t SIGMA[10][16] = {
    {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15},
    {14, 10, 4, 8, 9, 15, 13, 6, 1, 12, 0, 2, 11, 7, 5, 3},
    {11, 8, 12, 0, 5, 2, 15, 13, 10, 14, 3, 6, 7, 1, 9, 4},
    {7, 9, 3, 1, 13, 12, 11, 14, 2, 6, 5, 10, 4, 0, 15, 8},
    {9, 0, 5, 7, 2, 4, 10, 15, 14, 1, 11, 12, 6, 8, 3, 13},
    {2, 12, 6, 10, 0, 11, 8, 3, 4, 13, 7, 5, 15, 14, 1, 9},
    {12, 5, 1, 15, 14, 13, 4, 10, 0, 7, 6, 3, 9, 2, 8, 11},
    {13, 11, 7, 14, 12, 1, 3, 9, 5, 0, 15, 4, 8, 6, 2, 10},
    {6, 15, 14, 9, 11, 3, 0, 8, 12, 2, 13, 7, 1, 4, 10, 5},
    {10, 2, 8, 4, 7, 6, 1, 5, 15, 11, 9, 14, 3, 12, 13, 0},
};

static uint32_t rotr(uint32_t x, unsigned n)
{
    return (x >> n) | (x << (32u - n));
}

static uint32_t load32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* RFC 7693 3.1: the mixing function G, rotations (16, 12, 8, 7) for BLAKE2s */
static void mix(uint32_t *v, int a, int b, int c, int d, uint32_t x, uint32_t y)
{
    v[a] = v[a] + v[b] + x;
    v[d] = rotr(v[d] ^ v[a], 16u);
    v[c] = v[c] + v[d];
    v[b] = rotr(v[b] ^ v[c], 12u);
    v[a] = v[a] + v[b] + y;
    v[d] = rotr(v[d] ^ v[a], 8u);
    v[c] = v[c] + v[d];
    v[b] = rotr(v[b] ^ v[c], 7u);
}

/* RFC 7693 3.2: the compression function F; last = 1 for the final block */
static void compress(wmr_blake2s_t *s, int last)
{
    uint32_t v[16];
    uint32_t m[16];
    int i;
    int r;
    for (i = 0; i < 8; ++i) {
        v[i] = s->h[i];
        v[i + 8] = IV[i];
    }
    v[12] ^= s->t[0];
    v[13] ^= s->t[1];
    if (last) {
        v[14] = ~v[14];
    }
    for (i = 0; i < 16; ++i) {
        m[i] = load32(s->buf + 4 * i);
    }
    for (r = 0; r < 10; ++r) {
        const uint8_t *z = SIGMA[r];
        mix(v, 0, 4, 8, 12, m[z[0]], m[z[1]]);
        mix(v, 1, 5, 9, 13, m[z[2]], m[z[3]]);
        mix(v, 2, 6, 10, 14, m[z[4]], m[z[5]]);
        mix(v, 3, 7, 11, 15, m[z[6]], m[z[7]]);
        mix(v, 0, 5, 10, 15, m[z[8]], m[z[9]]);
        mix(v, 1, 6, 11, 12, m[z[10]], m[z[11]]);
        mix(v, 2, 7, 8, 13, m[z[12]], m[z[13]]);
        mix(v, 3, 4, 9, 14, m[z[14]], m[z[15]]);
    }
    for (i = 0; i < 8; ++i) {
        s->h[i] ^= v[i] ^ v[i + 8];
    }
}

static void count(wmr_blake2s_t *s, uint32_t n)
{
    s->t[0] += n;
    if (s->t[0] < n) {
        s->t[1] += 1u;
    }
}

int wmr_blake2s_init(wmr_blake2s_t *s, size_t outlen, const uint8_t *key, size_t keylen)
{
    size_t i;
    if (outlen == 0u || outlen > WMR_BLAKE2S_MAX_OUT || keylen > WMR_BLAKE2S_MAX_KEY
        || (keylen > 0u && key == (const uint8_t *)0)) {
        return -1;
    }
    for (i = 0; i < 8u; ++i) {
        s->h[i] = IV[i];
    }
    /* parameter block: digest length, key length, fanout 1, depth 1 */
    s->h[0] ^= 0x01010000u ^ ((uint32_t)keylen << 8) ^ (uint32_t)outlen;
    s->t[0] = s->t[1] = 0u;
    s->n = 0u;
    s->outlen = outlen;
    for (i = 0; i < WMR_BLAKE2S_BLOCK; ++i) {
        s->buf[i] = 0u;
    }
    if (keylen > 0u) {
        /* the key, zero-padded to a whole block, is the first block of the message */
        for (i = 0; i < keylen; ++i) {
            s->buf[i] = key[i];
        }
        s->n = WMR_BLAKE2S_BLOCK;
    }
    return 0;
}

void wmr_blake2s_flush(wmr_blake2s_t *s)
{
    if (s->n == WMR_BLAKE2S_BLOCK) {
        count(s, WMR_BLAKE2S_BLOCK);
        compress(s, 0);
        s->n = 0u;
    }
}

void wmr_blake2s_update(wmr_blake2s_t *s, const uint8_t *data, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        if (s->n == WMR_BLAKE2S_BLOCK) {
            /* a full block is compressed only once more data follows: the last block,
             * full or not, is the final one */
            count(s, WMR_BLAKE2S_BLOCK);
            compress(s, 0);
            s->n = 0u;
        }
        s->buf[s->n++] = data[i];
    }
}

void wmr_blake2s_final(wmr_blake2s_t *s, uint8_t *out)
{
    size_t i;
    count(s, (uint32_t)s->n);
    for (i = s->n; i < WMR_BLAKE2S_BLOCK; ++i) {
        s->buf[i] = 0u;
    }
    compress(s, 1);
    for (i = 0; i < s->outlen; ++i) {
        out[i] = (uint8_t)(s->h[i / 4u] >> (8u * (i % 4u)));
    }
}

int wmr_blake2s(uint8_t *out, size_t outlen, const uint8_t *key, size_t keylen, const uint8_t *data, size_t n)
{
    wmr_blake2s_t s;
    if (wmr_blake2s_init(&s, outlen, key, keylen) != 0) {
        return -1;
    }
    wmr_blake2s_update(&s, data, n);
    wmr_blake2s_final(&s, out);
    return 0;
}
