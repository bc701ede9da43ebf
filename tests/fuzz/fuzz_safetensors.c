/* libFuzzer target for the safetensors header parser and the SeReNet model validation on top of it.
 * Built and run by tools/fuzz_safetensors.sh (clang -fsanitize=fuzzer,address,undefined); seeds in
 * tests/fuzz/safetensors_seeds/. */
#include "recon/error.h"
#include "recon/safetensors.h"
#include "recon/serenet.h"

#include <stddef.h>
#include <stdint.h>
#include <string.h>

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    slfm_safetensors st;
    if (slfm_safetensors_parse(data, size, "fuzz", &st) != 0) {
        /* A rejection must say why. */
        if (slfm_error()[0] == 0)
            __builtin_trap();
        return 0;
    }
    /* Touch what the parser promised: names, metadata, every tensor's bytes inside the buffer. */
    volatile uint8_t sink = 0;
    for (size_t i = 0; i < st.ntensors; i++) {
        const slfm_st_tensor *t = &st.tensors[i];
        if (t->end > st.data_len || t->begin > t->end || strlen(t->name) > size)
            __builtin_trap();
        if (t->end > t->begin)
            sink ^= st.data[t->begin] ^ st.data[t->end - 1];
    }
    for (size_t i = 0; i < st.nmeta; i++)
        sink ^= (uint8_t)st.meta_keys[i][0] ^ (uint8_t)st.meta_values[i][0];
    (void)sink;
    slfm_serenet net;
    if (slfm_serenet_from_safetensors(&st, "fuzz", &net) == 0)
        slfm_serenet_free(&net);
    slfm_safetensors_free(&st);
    return 0;
}
