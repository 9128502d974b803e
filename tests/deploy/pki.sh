# Certificates for the TLS tests (sourced): a CA, and certificates it signs.
# make_ca DIR NAME: DIR/NAME.pem and DIR/NAME.key, a self-signed CA with CN NAME.
make_ca() {
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 2 -subj "/CN=$2" \
    -keyout "$1/$2.key" -out "$1/$2.pem" 2> /dev/null
}
# make_cert DIR NAME CA SUBJECT-ALT-NAMES EXTENDED-KEY-USAGE: DIR/NAME.pem (CN NAME, signed by
# DIR/CA.pem) and DIR/NAME.key.
make_cert() {
  openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$2" \
    -keyout "$1/$2.key" -out "$1/$2.csr" 2> /dev/null
  printf 'subjectAltName=%s\nextendedKeyUsage=%s\n' "$4" "$5" > "$1/$2.ext"
  openssl x509 -req -in "$1/$2.csr" -CA "$1/$3.pem" -CAkey "$1/$3.key" -CAcreateserial -days 2 \
    -extfile "$1/$2.ext" -out "$1/$2.pem" 2> /dev/null
}
