/* A region of a JPEG's luminance decoded with libjpeg-turbo: the rows above it skipped (entropy-decoded only,
 * no inverse DCT), the columns beside it cropped (jpeg_crop_scanline: no inverse DCT outside them), and
 * decoding stopped below it. The pixels decoded are those a whole decode gives (same DCT, no colour).
 *
 * decode_gray_region(data, out, x0, y0, x1, y1) -> (x0, y0, x1, y1) decoded
 *   data: the JPEG (any buffer); out: a writable C-contiguous uint8 buffer of height * width bytes (the whole
 *   image, row after row), of which the region's pixels are written. The region decoded may reach further
 *   left and right than asked (to whole MCU columns). The interpreter lock is released while decoding.
 *   ValueError with libjpeg's message for a damaged JPEG (its warnings too: data that decodes with a warning
 *   is corrupt) or a buffer of the wrong size. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <setjmp.h>
#include <stdio.h>
#include <string.h>

#include <jpeglib.h>

#ifndef LIBJPEG_TURBO_VERSION
#error "libjpeg-turbo is needed (jpeg_skip_scanlines, jpeg_crop_scanline)"
#endif

typedef struct {
    struct jpeg_error_mgr pub;
    jmp_buf jump;
    char message[JMSG_LENGTH_MAX];
} ErrorManager;

static void on_error(j_common_ptr cinfo) {
    ErrorManager *err = (ErrorManager *)cinfo->err;
    (*cinfo->err->format_message)(cinfo, err->message);
    longjmp(err->jump, 1);
}

static void on_message(j_common_ptr cinfo, int level) {
    if (level < 0) { /* a warning: corrupt data that libjpeg would patch over */
        on_error(cinfo);
    }
}

#define BATCH_ROWS 16

static PyObject *decode_gray_region(PyObject *self, PyObject *args) {
    Py_buffer data, out;
    int x0, y0, x1, y1;
    if (!PyArg_ParseTuple(args, "y*w*iiii", &data, &out, &x0, &y0, &x1, &y1)) {
        return NULL;
    }
    struct jpeg_decompress_struct cinfo;
    ErrorManager err;
    int failed = 0, bad_size = 0;
    JDIMENSION width = 0, height = 0, left = 0, cropped = 0;
    unsigned char *pixels = (unsigned char *)out.buf;
    memset(&cinfo, 0, sizeof(cinfo));
    err.message[0] = '\0';
    cinfo.err = jpeg_std_error(&err.pub);
    err.pub.error_exit = on_error;
    err.pub.emit_message = on_message;

    Py_BEGIN_ALLOW_THREADS
    jpeg_create_decompress(&cinfo);
    if (setjmp(err.jump)) {
        failed = 1;
    } else {
        jpeg_mem_src(&cinfo, (const unsigned char *)data.buf, (unsigned long)data.len);
        jpeg_read_header(&cinfo, TRUE);
        cinfo.out_color_space = JCS_GRAYSCALE;
        width = cinfo.image_width;
        height = cinfo.image_height;
        if ((Py_ssize_t)width * (Py_ssize_t)height != out.len) {
            bad_size = 1;
        } else {
            JDIMENSION top = (JDIMENSION)(y0 < 0 ? 0 : y0 > (int)height ? height : y0);
            JDIMENSION bottom = (JDIMENSION)(y1 < (int)top ? top : y1 > (int)height ? height : y1);
            JDIMENSION right = (JDIMENSION)(x1 < 0 ? 0 : x1 > (int)width ? width : x1);
            left = (JDIMENSION)(x0 < 0 ? 0 : x0 > (int)right ? right : x0);
            if (bottom > top && right > left) {
                jpeg_start_decompress(&cinfo);
                cropped = right - left;
                if (left > 0 || right < width) {
                    jpeg_crop_scanline(&cinfo, &left, &cropped);
                }
                if (top > 0) {
                    jpeg_skip_scanlines(&cinfo, top);
                }
                while (cinfo.output_scanline < bottom) {
                    JSAMPROW rows[BATCH_ROWS];
                    JDIMENSION n = bottom - cinfo.output_scanline;
                    if (n > BATCH_ROWS) {
                        n = BATCH_ROWS;
                    }
                    for (JDIMENSION k = 0; k < n; k++) {
                        rows[k] = pixels + (size_t)(cinfo.output_scanline + k) * width + left;
                    }
                    jpeg_read_scanlines(&cinfo, rows, n);
                }
                y0 = (int)top;
                y1 = (int)bottom;
            } else {
                y0 = y1 = (int)top;
                cropped = 0;
            }
        }
    }
    jpeg_destroy_decompress(&cinfo);
    Py_END_ALLOW_THREADS

    PyBuffer_Release(&data);
    PyBuffer_Release(&out);
    if (failed) {
        PyErr_Format(PyExc_ValueError, "%s", err.message[0] ? err.message : "not a readable JPEG");
        return NULL;
    }
    if (bad_size) {
        PyErr_Format(PyExc_ValueError, "the output holds %zd bytes, the %ux%u JPEG needs %zu", out.len, width,
                     height, (size_t)width * height);
        return NULL;
    }
    return Py_BuildValue("(iiii)", (int)left, y0, (int)(left + cropped), y1);
}

static PyMethodDef methods[] = {
    {"decode_gray_region", decode_gray_region, METH_VARARGS,
     "decode_gray_region(data, out, x0, y0, x1, y1) -> (x0, y0, x1, y1): a region of a JPEG's luminance "
     "decoded into out (the whole image's uint8 buffer); the region decoded is returned."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_cropjpeg",
                                    "A region of a JPEG's luminance decoded with libjpeg-turbo.", -1, methods};

PyMODINIT_FUNC PyInit__cropjpeg(void) { return PyModule_Create(&module); }
