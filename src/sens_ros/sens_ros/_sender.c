/* A sender thread for serialized ROS messages that never takes the GIL (sens_ros/outbox.py).
 *
 * The caller (a 1 kHz loop, holding the GIL) copies a message's bytes into a bounded queue:
 * a mutex no one holds across a send, a malloc, a memcpy. A POSIX thread of this module
 * hands them, in order, to rcl_publish_serialized_message. A send Fast DDS blocks (333 ms for
 * a new reader's shared memory, eProsima/Fast-DDS#6535) delays this thread only; it holds no
 * Python state, so it cannot slow the loop down by taking the GIL (a Python sender did).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* rcl_serialized_message_t (rcutils_uint8_array_t): the bytes, and an allocator (five
 * pointers) that publishing never calls. */
typedef struct {
  uint8_t *buffer;
  size_t buffer_length;
  size_t buffer_capacity;
  void *allocator[5];
} serialized_message;

/* rcl_publish_serialized_message(publisher, message, allocation) -> rcl_ret_t (0: ok) */
typedef int (*publish_fn)(const void *, const serialized_message *, void *);

typedef struct {
  const void *publisher; /* rcl_publisher_t *, alive until the sender is closed */
  uint8_t *data;
  size_t size;
} item;

typedef struct {
  PyObject_HEAD
  publish_fn publish;
  item *ring;
  size_t capacity, head, tail; /* head: next to send; tail: next free (both only grow) */
  pthread_mutex_t lock;
  pthread_cond_t ready;
  pthread_t thread;
  int started, stopping, abandoned, joined;
  unsigned long long sent, dropped, failed, unsent;
} Sender;

static void *run(void *arg) {
  Sender *s = arg;
  pthread_mutex_lock(&s->lock);
  for (;;) {
    while (s->head == s->tail && !s->stopping) pthread_cond_wait(&s->ready, &s->lock);
    if (s->abandoned) { /* close gave up: after it returns, no publisher may be touched */
      for (; s->head != s->tail; s->head++, s->unsent++) free(s->ring[s->head % s->capacity].data);
      break;
    }
    if (s->head == s->tail) break; /* closed, and everything queued went out */
    item it = s->ring[s->head % s->capacity];
    pthread_mutex_unlock(&s->lock);
    serialized_message msg = {it.data, it.size, it.size, {0}};
    int rc = s->publish(it.publisher, &msg, NULL);
    free(it.data);
    pthread_mutex_lock(&s->lock);
    s->head++;
    if (rc == 0)
      s->sent++;
    else
      s->failed++;
  }
  pthread_mutex_unlock(&s->lock);
  return NULL;
}

static int Sender_init(Sender *s, PyObject *args, PyObject *kwds) {
  static char *names[] = {"publish_address", "capacity", NULL};
  unsigned long long address;
  Py_ssize_t capacity;
  if (s->started) {
    PyErr_SetString(PyExc_RuntimeError, "a Sender is started once");
    return -1;
  }
  if (!PyArg_ParseTupleAndKeywords(args, kwds, "Kn", names, &address, &capacity)) return -1;
  if (address == 0 || capacity <= 0) {
    PyErr_SetString(PyExc_ValueError, "a Sender needs the publish function and a capacity > 0");
    return -1;
  }
  s->publish = (publish_fn)(uintptr_t)address;
  s->capacity = (size_t)capacity;
  s->ring = calloc(s->capacity, sizeof(item));
  if (s->ring == NULL) {
    PyErr_NoMemory();
    return -1;
  }
  pthread_mutex_init(&s->lock, NULL);
  pthread_cond_init(&s->ready, NULL);
  int err = pthread_create(&s->thread, NULL, run, s);
  if (err != 0) {
    PyErr_Format(PyExc_RuntimeError, "the sender thread did not start: %s", strerror(err));
    return -1;
  }
  s->started = 1;
  return 0;
}

/* push(publisher_address, data) -> bool: queued (False: the queue was full, dropped). */
static PyObject *Sender_push(Sender *s, PyObject *const *args, Py_ssize_t nargs) {
  Py_buffer view;
  if (nargs != 2) {
    PyErr_SetString(PyExc_TypeError, "push(publisher_address, data)");
    return NULL;
  }
  unsigned long long publisher = PyLong_AsUnsignedLongLong(args[0]);
  if (PyErr_Occurred()) return NULL;
  if (PyObject_GetBuffer(args[1], &view, PyBUF_SIMPLE) < 0) return NULL;
  uint8_t *copy = malloc(view.len > 0 ? (size_t)view.len : 1);
  if (copy == NULL) {
    PyBuffer_Release(&view);
    return PyErr_NoMemory();
  }
  memcpy(copy, view.buf, (size_t)view.len);
  item it = {(const void *)(uintptr_t)publisher, copy, (size_t)view.len};
  PyBuffer_Release(&view);
  int queued = 0;
  pthread_mutex_lock(&s->lock);
  if (!s->stopping && s->tail - s->head < s->capacity) {
    s->ring[s->tail++ % s->capacity] = it;
    queued = 1;
    pthread_cond_signal(&s->ready);
  } else {
    s->dropped++;
  }
  pthread_mutex_unlock(&s->lock);
  if (!queued) free(copy);
  return PyBool_FromLong(queued);
}

static int timed_join(Sender *s, double timeout) {
  struct timespec until;
  clock_gettime(CLOCK_REALTIME, &until);
  long long ns = until.tv_nsec + (long long)(timeout * 1e9);
  until.tv_sec += (time_t)(ns / 1000000000LL);
  until.tv_nsec = (long)(ns % 1000000000LL);
  int err;
  Py_BEGIN_ALLOW_THREADS
  err = pthread_timedjoin_np(s->thread, NULL, &until);
  Py_END_ALLOW_THREADS
  if (err == 0) s->joined = 1;
  return err;
}

/* Stop taking messages and let the thread send what is queued, within `timeout` seconds;
 * then drop what is left (the thread starts no other send) and wait up to `timeout` more for
 * the send in flight. 0: the thread ended (the GIL is released meanwhile; it never needs it). */
static int stop_and_join(Sender *s, double timeout) {
  if (!s->started || s->joined) return 0;
  pthread_mutex_lock(&s->lock);
  s->stopping = 1;
  pthread_cond_signal(&s->ready);
  pthread_mutex_unlock(&s->lock);
  if (timed_join(s, timeout) == 0) return 0;
  pthread_mutex_lock(&s->lock);
  s->abandoned = 1;
  pthread_mutex_unlock(&s->lock);
  return timed_join(s, timeout);
}

/* close(timeout) -> bool: the thread ended (stop_and_join); what it could not send in
 * `timeout` is dropped and counted as unsent. False: a send never returned. */
static PyObject *Sender_close(Sender *s, PyObject *arg) {
  double timeout = PyFloat_AsDouble(arg);
  if (PyErr_Occurred()) return NULL;
  if (timeout < 0) timeout = 0;
  return PyBool_FromLong(stop_and_join(s, timeout) == 0);
}

static PyObject *Sender_counts(Sender *s, PyObject *unused) {
  pthread_mutex_lock(&s->lock);
  PyObject *counts = Py_BuildValue("{sKsKsKsKsn}", "sent", s->sent, "dropped", s->dropped,
                                   "failed", s->failed, "unsent", s->unsent, "queued",
                                   (Py_ssize_t)(s->tail - s->head));
  pthread_mutex_unlock(&s->lock);
  return counts;
}

static void Sender_dealloc(Sender *s) {
  /* A thread still in a send after two seconds keeps the sender: it is never freed. */
  if (stop_and_join(s, 1.0) != 0) return;
  if (s->started) {
    pthread_cond_destroy(&s->ready);
    pthread_mutex_destroy(&s->lock);
  }
  free(s->ring);
  Py_TYPE(s)->tp_free((PyObject *)s);
}

static PyMethodDef Sender_methods[] = {
    {"push", (PyCFunction)(void (*)(void))Sender_push, METH_FASTCALL,
     "push(publisher_address, data) -> bool: queue a serialized message (False: full, dropped)"},
    {"close", (PyCFunction)Sender_close, METH_O,
     "close(timeout) -> bool: send what is queued in timeout, drop the rest, end the thread "
     "(False: a send never returned)"},
    {"counts", (PyCFunction)Sender_counts, METH_NOARGS,
     "counts() -> dict: messages sent, dropped (queue full), failed (rcl refused), unsent "
     "(dropped at close), queued"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject SenderType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "sens_ros._sender.Sender",
    .tp_basicsize = sizeof(Sender),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Sender(publish_address, capacity): publish serialized messages from a thread "
              "without the GIL",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Sender_init,
    .tp_dealloc = (destructor)Sender_dealloc,
    .tp_methods = Sender_methods,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_sender",
                                    "A sender thread for serialized ROS messages, without the GIL.",
                                    -1, NULL};

PyMODINIT_FUNC PyInit__sender(void) {
  if (PyType_Ready(&SenderType) < 0) return NULL;
  PyObject *m = PyModule_Create(&module);
  if (m == NULL) return NULL;
  Py_INCREF(&SenderType);
  if (PyModule_AddObject(m, "Sender", (PyObject *)&SenderType) < 0) {
    Py_DECREF(&SenderType);
    Py_DECREF(m);
    return NULL;
  }
  return m;
}
