/* CRC-32 of crc32.c (zlib's polynomial), exported to the module table in native.c. */
#ifndef OCC_CRC32_H
#define OCC_CRC32_H

#include <Python.h>
#include <stddef.h>
#include <stdint.h>

uint32_t occ_crc32(const uint8_t *buf, size_t n, uint32_t crc, int allow_simd);
PyObject *occ_py_crc32(PyObject *self, PyObject *args);

#endif
