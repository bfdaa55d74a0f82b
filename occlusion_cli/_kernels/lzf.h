/* The LZF decoder of lzf.c, exported to the module table in native.c. */
#ifndef OCC_LZF_H
#define OCC_LZF_H

#include <Python.h>
#include <stdint.h>

enum {
    LZF_OK = 0,
    LZF_LITERAL_PAST_END,
    LZF_LENGTH_MISSING,
    LZF_OFFSET_MISSING,
    LZF_BAD_REFERENCE,
    LZF_OUTPUT_OVERFLOW,
};

int occ_lzf_decode(const uint8_t *in, Py_ssize_t in_len, uint8_t *out, Py_ssize_t out_len,
                   Py_ssize_t *written, Py_ssize_t *bad_token);
PyObject *occ_py_lzf_decompress(PyObject *self, PyObject *args);
int occ_lzf_set_level(int level);

#endif
